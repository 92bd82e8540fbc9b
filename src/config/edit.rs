//! Edits of campaign TOML files that keep every other line.

/// A 3-vector as a TOML array, every digit kept.
pub fn fmt_vec(v: &[f64; 3]) -> String {
    format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2])
}

/// A 3×3 matrix as a TOML array of rows, every digit kept.
pub fn fmt_matrix(m: &[[f64; 3]; 3]) -> String {
    format!("[{}, {}, {}]", fmt_vec(&m[0]), fmt_vec(&m[1]), fmt_vec(&m[2]))
}

/// Sets `keys` (name, TOML value text) in table `[table]`, keeping every other line
/// (comments included); keys that are missing are added under the table's header, in the
/// given order. Arrays spanning several lines are replaced whole. None without the table.
pub fn replace_keys(text: &str, table: &str, keys: &[(&str, String)]) -> Option<String> {
    let header = format!("[{table}]");
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.iter().position(|l| l.trim() == header)?;
    // A table header, not an array's continuation line such as `  [0, 1, 0],`.
    let is_header = |l: &str| {
        let t = l.trim_start();
        t.starts_with('[') && t.trim_start_matches('[').chars().next().is_some_and(|c| c.is_alphabetic() || c == '_' || c == '"')
    };
    let end = lines[start + 1..].iter().position(|l| is_header(l)).map_or(lines.len(), |k| start + 1 + k);
    let mut out: Vec<String> = lines[..=start].iter().map(|s| s.to_string()).collect();
    let mut written = vec![false; keys.len()];
    let mut i = start + 1;
    while i < end {
        let l = lines[i];
        let key = l.split('=').next().map(str::trim).unwrap_or("");
        if let Some(k) = keys.iter().position(|(name, _)| *name == key).filter(|_| l.contains('=')) {
            // Skip to the line that closes the value (brackets balance).
            let mut depth: i64 = 0;
            let mut j = i;
            loop {
                let code = lines[j].split('#').next().unwrap_or("");
                depth += code.matches('[').count() as i64 - code.matches(']').count() as i64;
                if depth <= 0 || j + 1 >= end {
                    break;
                }
                j += 1;
            }
            out.push(format!("{} = {}", keys[k].0, keys[k].1));
            written[k] = true;
            i = j + 1;
            continue;
        }
        out.push(l.to_string());
        i += 1;
    }
    let insert: Vec<String> = keys.iter().zip(&written).filter(|(_, w)| !**w).map(|((k, v), _)| format!("{k} = {v}")).collect();
    out.splice(start + 1..start + 1, insert);
    out.extend(lines[end..].iter().map(|s| s.to_string()));
    let mut s = out.join("\n");
    if text.ends_with('\n') {
        s.push('\n');
    }
    Some(s)
}

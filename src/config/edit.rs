//! Edits of campaign TOML files that keep every other line.

/// A 3-vector as a TOML array, every digit kept.
pub fn fmt_vec(v: &[f64; 3]) -> String {
    format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2])
}

/// A 3×3 matrix as a TOML array of rows, every digit kept.
pub fn fmt_matrix(m: &[[f64; 3]; 3]) -> String {
    format!("[{}, {}, {}]", fmt_vec(&m[0]), fmt_vec(&m[1]), fmt_vec(&m[2]))
}

/// Sets `keys` (name, TOML value text) in table `[table]` (a dotted name such as
/// `cameras.tir`), keeping every other key, comment and blank line as written; a replaced
/// value keeps the comment after it, and keys that are missing are added at the end of the
/// table. None when `text` is not TOML, has no such table, or a value is not a TOML value.
pub fn replace_keys(text: &str, table: &str, keys: &[(&str, String)]) -> Option<String> {
    let mut doc: toml_edit::DocumentMut = text.parse().ok()?;
    let mut item = doc.as_item_mut();
    for part in table.split('.') {
        item = item.get_mut(part)?;
    }
    let t = item.as_table_mut()?;
    for (key, text) in keys {
        let mut value: toml_edit::Value = text.parse().ok()?;
        match t.get_mut(key).and_then(|i| i.as_value_mut()) {
            Some(old) => {
                *value.decor_mut() = old.decor().clone();
                *old = value;
            }
            None => {
                t.insert(key, toml_edit::Item::Value(value));
            }
        }
    }
    Some(doc.to_string())
}

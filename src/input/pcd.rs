//! PCD reader (the Point Cloud Library's format, v0.7 and earlier): `DATA ascii`, `binary`
//! (rows of packed fields) and `binary_compressed` (LZF of the fields stored one after the
//! other); organised (WIDTH × HEIGHT) and unorganised clouds. `x y z` as F 4 or F 8;
//! `intensity` becomes the intensity, `label` the label; other fields (`rgb`, `normal_x`, …)
//! are skipped. Points whose coordinates are not finite are PCL's invalid points (an
//! organised cloud marks the pixels without a depth so) and are left out: a PCD scan's `point`
//! numbers its valid points in file order.
use crate::error::{Error, Result};
use crate::input::points::LidarPoints;
use std::path::Path;

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

impl Field {
    fn bytes(&self) -> usize {
        self.size * self.count
    }
    /// Value `k` of this field at `b` (the field's first byte), little-endian.
    fn value(&self, b: &[u8], k: usize) -> f64 {
        let b = &b[k * self.size..];
        match (self.kind, self.size) {
            (b'F', 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (b'F', 8) => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            (b'U', 1) => b[0] as f64,
            (b'U', 2) => u16::from_le_bytes([b[0], b[1]]) as f64,
            (b'U', 4) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (b'I', 1) => b[0] as i8 as f64,
            (b'I', 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
            (b'I', 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (b'U', 8) => u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
            (b'I', 8) => i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
            _ => f64::NAN,
        }
    }
}

/// Reads a `.pcd` file.
pub fn read_pcd(path: &Path) -> Result<LidarPoints> {
    let data = std::fs::read(path).map_err(|e| Error::input(path, e))?;
    let bad = |what: String| Error::input(path, what);
    // The header: keyword lines up to and including DATA.
    let mut fields: Vec<Field> = Vec::new();
    let (mut sizes, mut kinds, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let (mut width, mut height, mut points) = (None, None, None);
    let mut pos = 0;
    let mut mode = None;
    while mode.is_none() {
        let end =
            data[pos..].iter().position(|b| *b == b'\n').map(|e| pos + e).ok_or_else(|| bad("not a PCD file (no DATA line)".into()))?;
        let line = std::str::from_utf8(&data[pos..end]).map_err(|_| bad("not a PCD file (header is not text)".into()))?.trim();
        pos = end + 1;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let key = words.next().unwrap_or("");
        let rest: Vec<&str> = words.collect();
        let num = |w: &str| w.parse::<usize>().map_err(|_| bad(format!("{key}: '{w}' is not a whole number")));
        match key {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => fields = rest.iter().map(|n| Field { name: n.to_string(), size: 0, kind: 0, count: 1 }).collect(),
            "SIZE" => sizes = rest.iter().map(|w| num(w)).collect::<Result<_>>()?,
            "TYPE" => kinds = rest.iter().map(|w| w.bytes().next().unwrap_or(0)).collect(),
            "COUNT" => counts = rest.iter().map(|w| num(w)).collect::<Result<_>>()?,
            "WIDTH" => width = Some(num(rest.first().copied().unwrap_or(""))?),
            "HEIGHT" => height = Some(num(rest.first().copied().unwrap_or(""))?),
            "POINTS" => points = Some(num(rest.first().copied().unwrap_or(""))?),
            "DATA" => mode = Some(rest.first().copied().unwrap_or("").to_string()),
            other if fields.is_empty() && pos < 64 => return Err(bad(format!("not a PCD file (first keyword '{other}')"))),
            other => return Err(bad(format!("unknown header keyword '{other}'"))),
        }
    }
    if fields.is_empty() || sizes.len() != fields.len() || kinds.len() != fields.len() {
        return Err(bad(format!("FIELDS, SIZE and TYPE name {}, {} and {} fields", fields.len(), sizes.len(), kinds.len())));
    }
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if counts.len() != fields.len() {
        return Err(bad(format!("COUNT names {} fields, FIELDS {}", counts.len(), fields.len())));
    }
    for (k, f) in fields.iter_mut().enumerate() {
        (f.size, f.kind, f.count) = (sizes[k], kinds[k], counts[k]);
        let known = matches!((f.kind, f.size), (b'F', 4 | 8) | (b'U' | b'I', 1 | 2 | 4 | 8));
        if !known || f.count == 0 || f.count > 1 << 16 {
            return Err(bad(format!("field {}: TYPE {} SIZE {} COUNT {} is not a PCD field", f.name, f.kind as char, f.size, f.count)));
        }
    }
    let n = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), Some(h)) => w.checked_mul(h).ok_or_else(|| bad("WIDTH × HEIGHT overflows".into()))?,
        _ => return Err(bad("no POINTS (nor WIDTH and HEIGHT)".into())),
    };
    if let (Some(w), Some(h)) = (width, height) {
        if w.checked_mul(h) != Some(n) {
            return Err(bad(format!("POINTS {n} is not WIDTH {w} × HEIGHT {h}")));
        }
    }
    let find = |name: &str| fields.iter().position(|f| f.name == name);
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(bad("no x, y and z fields".into()));
    };
    for i in [ix, iy, iz] {
        if fields[i].kind != b'F' {
            return Err(bad(format!("field {} must be F (float), is {}", fields[i].name, fields[i].kind as char)));
        }
    }
    let (iint, ilab) = (find("intensity"), find("label"));
    let row: usize = fields.iter().map(Field::bytes).sum();
    let body = &data[pos..];
    // Each field's values as one run of bytes per point: (bytes, stride between points).
    let columns: Vec<(Vec<u8>, usize)>;
    let layout: Vec<(&[u8], usize)> = match mode.as_deref() {
        Some("binary") => {
            let need = n.checked_mul(row).ok_or_else(|| bad("POINTS × point size overflows".into()))?;
            if body.len() < need {
                return Err(bad(format!("truncated: {n} points of {row} bytes need {need} bytes, the data holds {}", body.len())));
            }
            let mut off = 0;
            fields
                .iter()
                .map(|f| {
                    let at = off;
                    off += f.bytes();
                    // No points: no bytes (the field offsets are past the empty data).
                    (body.get(at..need).unwrap_or(&[]), row)
                })
                .collect()
        }
        Some("binary_compressed") => {
            let word = |k: usize| body.get(k..k + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
            let (Some(packed), Some(size)) = (word(0), word(4)) else { return Err(bad("truncated: no compressed sizes".into())) };
            let need = n.checked_mul(row).ok_or_else(|| bad("POINTS × point size overflows".into()))?;
            if size != need {
                return Err(bad(format!("the compressed data unpacks to {size} bytes, {n} points of {row} bytes are {need}")));
            }
            // An LZF back reference of 3 bytes unpacks to 264 at most: a larger announced size
            // is a lie that would only reserve memory.
            if size > packed.saturating_mul(88) + 64 {
                return Err(bad(format!("{packed} compressed bytes cannot unpack to the {size} announced")));
            }
            let src = body
                .get(8..8 + packed)
                .ok_or_else(|| bad(format!("truncated: {packed} compressed bytes announced, {} there", body.len().saturating_sub(8))))?;
            let plain = lzf_decompress(src, size).map_err(|e| bad(format!("corrupt compressed data: {e}")))?;
            // Fields stored one after the other: field k's n values from its offset.
            let mut off = 0;
            columns = fields
                .iter()
                .map(|f| {
                    let at = off;
                    off += f.bytes() * n;
                    (plain[at..at + f.bytes() * n].to_vec(), f.bytes())
                })
                .collect();
            columns.iter().map(|(c, s)| (c.as_slice(), *s)).collect()
        }
        Some("ascii") => return read_ascii(path, body, &fields, n, (ix, iy, iz), iint, ilab),
        Some(other) => return Err(bad(format!("DATA {other} is not ascii, binary or binary_compressed"))),
        None => unreachable!("the loop ends on DATA"),
    };
    let value = |f: usize, k: usize| {
        let (bytes, stride) = layout[f];
        fields[f].value(&bytes[k * stride..], 0)
    };
    let mut out = LidarPoints::with_capacity(n, iint.is_some(), ilab.is_some());
    for k in 0..n {
        let p = [value(ix, k), value(iy, k), value(iz, k)];
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        out.xyz.push(p);
        if let (Some(i), Some(v)) = (iint, out.intensity.as_mut()) {
            v.push(value(i, k) as f32);
        }
        if let (Some(i), Some(v)) = (ilab, out.label.as_mut()) {
            v.push(value(i, k) as i32);
        }
    }
    Ok(out)
}

fn read_ascii(
    path: &Path,
    body: &[u8],
    fields: &[Field],
    n: usize,
    (ix, iy, iz): (usize, usize, usize),
    iint: Option<usize>,
    ilab: Option<usize>,
) -> Result<LidarPoints> {
    let text = std::str::from_utf8(body).map_err(|_| Error::input(path, "ascii data is not text"))?;
    // Where each field's first value sits in a line of values.
    let starts: Vec<usize> = fields
        .iter()
        .scan(0, |at, f| {
            let s = *at;
            *at += f.count;
            Some(s)
        })
        .collect();
    let per_line: usize = fields.iter().map(|f| f.count).sum();
    let mut out = LidarPoints::with_capacity(n.min(body.len() / (2 * per_line) + 1), iint.is_some(), ilab.is_some());
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    for k in 0..n {
        let line = lines.next().ok_or_else(|| Error::input(path, format!("truncated: POINTS {n}, the data ends in point {k}")))?;
        let v: Vec<f64> = line
            .split_ascii_whitespace()
            .map(|w| w.parse::<f64>().map_err(|_| Error::input(path, format!("point {k}: '{w}' is not a number"))))
            .collect::<Result<_>>()?;
        if v.len() != per_line {
            return Err(Error::input(path, format!("point {k}: {} values, the fields take {per_line}", v.len())));
        }
        let p = [v[starts[ix]], v[starts[iy]], v[starts[iz]]];
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        out.xyz.push(p);
        if let (Some(i), Some(o)) = (iint, out.intensity.as_mut()) {
            o.push(v[starts[i]] as f32);
        }
        if let (Some(i), Some(o)) = (ilab, out.label.as_mut()) {
            o.push(v[starts[i]] as i32);
        }
    }
    Ok(out)
}

/// LZF (liblzf, as PCL writes it): literal runs (a control byte under 32: that many plus one
/// bytes follow) and back references (length in the top 3 bits, 7 meaning a length byte
/// follows; offset in the low 5 bits and the next byte). Exactly `size` bytes, or an error.
pub fn lzf_decompress(src: &[u8], size: usize) -> std::result::Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(size);
    let mut i = 0;
    while i < src.len() {
        let ctrl = src[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let lit = src.get(i..i + run).ok_or("a literal run past the end")?;
            if out.len() + run > size {
                return Err("more data than announced".into());
            }
            out.extend_from_slice(lit);
            i += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *src.get(i).ok_or("a length byte past the end")? as usize;
                i += 1;
            }
            let low = *src.get(i).ok_or("an offset byte past the end")? as usize;
            i += 1;
            let back = ((ctrl & 0x1f) << 8) + low + 1;
            let from = out.len().checked_sub(back).ok_or("a back reference before the start")?;
            if out.len() + len + 2 > size {
                return Err("more data than announced".into());
            }
            for k in 0..len + 2 {
                let b = out[from + k];
                out.push(b);
            }
        }
    }
    if out.len() != size {
        return Err(format!("{} bytes unpacked, {size} announced", out.len()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lzf_literals_and_back_references() {
        // "abcabcabcX": literal "abc", a back reference of length 6 to offset 3, literal "X".
        let packed = [2, b'a', b'b', b'c', (4 << 5), 2, 0, b'X'];
        assert_eq!(lzf_decompress(&packed, 10).unwrap(), b"abcabcabcX");
        assert!(lzf_decompress(&packed, 9).is_err());
        assert!(lzf_decompress(&[0x20, 5], 3).is_err(), "a reference before the start");
        assert!(lzf_decompress(&[5, 1], 6).is_err(), "a literal past the end");
    }

    #[test]
    fn the_three_encodings_read_alike() {
        let dir = tempfile::tempdir().unwrap();
        let header = |data: &str| {
            format!("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA {data}\n")
        };
        let pts = [[1.0f32, 2.0, 3.0, 10.0], [f32::NAN, f32::NAN, f32::NAN, 0.0], [4.0, 5.0, 6.5, 20.0]];
        let ascii = header("ascii") + "1 2 3 10\nnan nan nan 0\n4 5 6.5 20\n";
        let mut binary = header("binary").into_bytes();
        for p in &pts {
            for v in p {
                binary.extend_from_slice(&v.to_le_bytes());
            }
        }
        // Column-major, packed as literal runs only (valid LZF).
        let mut plain = Vec::new();
        for f in 0..4 {
            for p in &pts {
                plain.extend_from_slice(&p[f].to_le_bytes());
            }
        }
        let mut packed = Vec::new();
        for chunk in plain.chunks(32) {
            packed.push(chunk.len() as u8 - 1);
            packed.extend_from_slice(chunk);
        }
        let mut compressed = header("binary_compressed").into_bytes();
        compressed.extend_from_slice(&(packed.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&(plain.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&packed);
        for (name, bytes) in [("a.pcd", ascii.into_bytes()), ("b.pcd", binary), ("c.pcd", compressed)] {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            let r = read_pcd(&p).unwrap();
            assert_eq!(r.xyz, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]], "{name}");
            assert_eq!(r.intensity, Some(vec![10.0, 20.0]), "{name}");
        }
    }
}

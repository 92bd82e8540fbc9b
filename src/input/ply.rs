//! PLY reader for LiDAR scans: ascii, binary little and big endian; `x y z` as float or double,
//! optional `intensity` and `label` of any numeric type; other elements and properties skipped.
use crate::error::{Error, Result};
use crate::input::points::LidarPoints;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    #[inline(always)]
    fn read(self, b: &[u8], be: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().expect("slice length checked by caller");
                (if be { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

impl Property {
    /// What a value of this property must be, for a message.
    fn type_name(&self) -> &'static str {
        match self {
            Property::Scalar { ty: Scalar::F32 | Scalar::F64, .. } => "number",
            Property::Scalar { .. } => "whole number",
            Property::List { .. } => "list (a whole-number count, then the items)",
        }
    }
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

struct Header {
    format: Format,
    elements: Vec<Element>,
    body_offset: usize,
}

fn parse_header(path: &Path, data: &[u8]) -> Result<Header> {
    let bad = |cause: String| Error::input(path, cause);
    if !data.starts_with(b"ply\n") && !data.starts_with(b"ply\r\n") {
        return Err(bad("not a PLY file (no 'ply' magic line)".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut pos = 0;
    loop {
        let Some(nl) = data[pos..].iter().position(|&c| c == b'\n') else {
            return Err(bad("PLY header has no 'end_header' line".into()));
        };
        let line = String::from_utf8_lossy(&data[pos..pos + nl]).trim().to_string();
        pos += nl + 1;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["ply"] | [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _version] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    other => return Err(bad(format!("unknown PLY format '{other}'"))),
                })
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| bad(format!("element '{name}' has an invalid count '{count}'")))?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            ["property", "list", c, i, _name] => {
                let (Some(count), Some(item)) = (Scalar::parse(c), Scalar::parse(i)) else {
                    return Err(bad(format!("unknown property type in '{line}'")));
                };
                let el = elements.last_mut().ok_or_else(|| bad(format!("property before any element: '{line}'")))?;
                el.properties.push(Property::List { count, item });
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty).ok_or_else(|| bad(format!("unknown property type '{ty}'")))?;
                let el = elements.last_mut().ok_or_else(|| bad(format!("property before any element: '{line}'")))?;
                el.properties.push(Property::Scalar { name: name.to_string(), ty });
            }
            ["end_header"] => break,
            _ => return Err(bad(format!("malformed PLY header line '{line}'"))),
        }
    }
    let format = format.ok_or_else(|| bad("PLY header has no 'format' line".into()))?;
    Ok(Header { format, elements, body_offset: pos })
}

/// Reads the vertices of a PLY file.
pub fn read_ply(path: &Path) -> Result<LidarPoints> {
    let data = std::fs::read(path).map_err(|e| Error::input(path, e))?;
    let header = parse_header(path, &data)?;
    let vi = header.elements.iter().position(|e| e.name == "vertex").ok_or_else(|| Error::input(path, "PLY has no 'vertex' element"))?;
    let vertex = &header.elements[vi];
    let find = |n: &str| vertex.properties.iter().position(|p| matches!(p, Property::Scalar { name, .. } if name == n));
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(Error::input(path, "vertex element lacks one of the properties x, y, z"));
    };
    for i in [ix, iy, iz] {
        if let Property::Scalar { ty, name } = &vertex.properties[i] {
            if !matches!(ty, Scalar::F32 | Scalar::F64) {
                return Err(Error::input(path, format!("property {name} must be float or double")));
            }
        }
    }
    let iint = find("intensity");
    let ilab = find("label");
    let n = vertex.count;
    let body = &data[header.body_offset..];
    let mut reader: Box<dyn ValueReader> = match header.format {
        Format::Ascii => Box::new(AsciiReader::new(body)),
        Format::BinaryLe => Box::new(BinaryReader { data: body, pos: 0, be: false }),
        Format::BinaryBe => Box::new(BinaryReader { data: body, pos: 0, be: true }),
    };
    let truncated = |what: &str| Error::input(path, format!("truncated: {what}"));
    // An element without properties takes no bytes, whatever its count says.
    for el in header.elements[..vi].iter().filter(|e| !e.properties.is_empty()) {
        for k in 0..el.count {
            skip_element(reader.as_mut(), el).map_err(|_| truncated(&format!("element '{}' instance {k} of {}", el.name, el.count)))?;
        }
    }
    // Room for the vertices the file can hold (every value takes a byte at least): a header's
    // count alone could ask for any amount of memory.
    let mut out = LidarPoints::with_capacity(n.min(body.len() / vertex.properties.len().max(1) + 1), iint.is_some(), ilab.is_some());
    let ends_in = |k: usize| truncated(&format!("the header declares {n} vertices, the data ends in vertex {k}"));
    // Binary vertices of scalars only (what scanners write) have a fixed stride: decoded row by
    // row from the bytes, not value by value through the reader (4.3 → 2.3 ms per 200 k points).
    let layout: Option<Vec<(usize, Scalar)>> = vertex
        .properties
        .iter()
        .scan(0usize, |offset, p| match p {
            Property::Scalar { ty, .. } => {
                let at = *offset;
                *offset += ty.size();
                Some(Some((at, *ty)))
            }
            Property::List { .. } => Some(None),
        })
        .collect();
    let be = header.format == Format::BinaryBe;
    let fixed = match (&layout, header.format) {
        (_, Format::Ascii) | (None, _) => None,
        (Some(l), _) => {
            let stride = l.last().map_or(0, |(at, ty)| at + ty.size());
            match reader.fixed_rows(n, stride) {
                Ok(start) => Some((&body[start..start + n * stride], stride)),
                Err(complete) => return Err(ends_in(complete)),
            }
        }
    };
    // Checks that do not build a Result per value: the errors are made only when one fails.
    let finite = |p: &[f64; 3]| p[0].is_finite() && p[1].is_finite() && p[2].is_finite();
    let non_finite =
        |k: usize, p: [f64; 3]| Error::input(path, format!("vertex {k} has a non-finite coordinate ({}, {}, {})", p[0], p[1], p[2]));
    // The cast saturates (NaN → 0), so a value that survives the round trip is an i32.
    let integral = |v: f64| f64::from(v as i32) == v;
    let non_integer = |k: usize, v: f64| Error::input(path, format!("vertex {k} has a non-integer label {v}"));
    if let (Some((rows, stride)), Some(layout)) = (fixed, &layout) {
        // The k-th value of property i.
        #[inline(always)]
        fn value(rows: &[u8], stride: usize, (at, ty): (usize, Scalar), be: bool, k: usize) -> f64 {
            ty.read(&rows[k * stride + at..], be)
        }
        let (px, py, pz) = (layout[ix], layout[iy], layout[iz]);
        for k in 0..n {
            let p = [value(rows, stride, px, be, k), value(rows, stride, py, be, k), value(rows, stride, pz, be, k)];
            if !finite(&p) {
                return Err(non_finite(k, p));
            }
            out.xyz.push(p);
        }
        if let (Some(i), Some(v)) = (iint, out.intensity.as_mut()) {
            v.extend((0..n).map(|k| value(rows, stride, layout[i], be, k) as f32));
        }
        if let (Some(i), Some(v)) = (ilab, out.label.as_mut()) {
            for k in 0..n {
                let l = value(rows, stride, layout[i], be, k);
                if !integral(l) {
                    return Err(non_integer(k, l));
                }
                v.push(l as i32);
            }
        }
    } else {
        let mut row = vec![0.0f64; vertex.properties.len()];
        for k in 0..n {
            for (j, p) in vertex.properties.iter().enumerate() {
                let v = match p {
                    Property::Scalar { ty, .. } => reader.scalar(*ty),
                    Property::List { count, item } => reader.list(*count, *item).map(|_| 0.0),
                };
                row[j] = match v {
                    Some(v) => v,
                    None => match reader.bad_value() {
                        Some(t) => return Err(Error::input(path, format!("vertex {k}: '{t}' is not a {}", p.type_name()))),
                        None => return Err(ends_in(k)),
                    },
                };
            }
            let p = [row[ix], row[iy], row[iz]];
            if !finite(&p) {
                return Err(non_finite(k, p));
            }
            out.xyz.push(p);
            if let (Some(i), Some(v)) = (iint, out.intensity.as_mut()) {
                v.push(row[i] as f32);
            }
            if let (Some(i), Some(v)) = (ilab, out.label.as_mut()) {
                if !integral(row[i]) {
                    return Err(non_integer(k, row[i]));
                }
                v.push(row[i] as i32);
            }
        }
    }
    // Elements after the vertices are skipped; leftover data means the header lied.
    for el in &header.elements[vi + 1..] {
        for k in 0..el.count {
            skip_element(reader.as_mut(), el).map_err(|_| truncated(&format!("element '{}' instance {k} of {}", el.name, el.count)))?;
        }
    }
    if reader.has_more() {
        return Err(Error::input(path, format!("the header declares {n} vertices but the file holds more data than that")));
    }
    Ok(out)
}

trait ValueReader {
    fn scalar(&mut self, ty: Scalar) -> Option<f64>;
    fn has_more(&mut self) -> bool;
    /// The text of a value that was there but is not one of its type (ASCII only).
    fn bad_value(&self) -> Option<&str> {
        None
    }
    /// Consumes `n` rows of `stride` bytes each: where in the body they start, or Err(rows
    /// there are) when the data ends before. Only binary readers have rows of bytes.
    fn fixed_rows(&mut self, n: usize, stride: usize) -> std::result::Result<usize, usize> {
        let _ = (n, stride);
        Err(0)
    }
    fn list(&mut self, count: Scalar, item: Scalar) -> Option<()> {
        let c = self.scalar(count)?;
        if !(c >= 0.0 && c.fract() == 0.0) {
            return None;
        }
        for _ in 0..c as usize {
            self.scalar(item)?;
        }
        Some(())
    }
}

fn skip_element(r: &mut dyn ValueReader, el: &Element) -> std::result::Result<(), ()> {
    for p in &el.properties {
        match p {
            Property::Scalar { ty, .. } => r.scalar(*ty).map(|_| ()),
            Property::List { count, item } => r.list(*count, *item),
        }
        .ok_or(())?;
    }
    Ok(())
}

struct BinaryReader<'a> {
    data: &'a [u8],
    pos: usize,
    be: bool,
}

impl ValueReader for BinaryReader<'_> {
    #[inline]
    fn scalar(&mut self, ty: Scalar) -> Option<f64> {
        let s = ty.size();
        let b = self.data.get(self.pos..self.pos + s)?;
        self.pos += s;
        Some(ty.read(b, self.be))
    }
    fn has_more(&mut self) -> bool {
        self.pos < self.data.len()
    }
    fn fixed_rows(&mut self, n: usize, stride: usize) -> std::result::Result<usize, usize> {
        let left = self.data.len() - self.pos;
        match n.checked_mul(stride) {
            Some(len) if len <= left => {
                self.pos += len;
                Ok(self.pos - len)
            }
            _ => Err(left / stride.max(1)),
        }
    }
}

struct AsciiReader<'a> {
    tokens: std::iter::Peekable<std::str::SplitAsciiWhitespace<'a>>,
    bad: Option<&'a str>,
}

impl<'a> AsciiReader<'a> {
    fn new(body: &'a [u8]) -> Self {
        // Non-UTF-8 bytes make the rest unreadable: treat as end of data.
        let text = match std::str::from_utf8(body) {
            Ok(t) => t,
            Err(e) => std::str::from_utf8(&body[..e.valid_up_to()]).unwrap_or(""),
        };
        Self { tokens: text.split_ascii_whitespace().peekable(), bad: None }
    }
}

impl ValueReader for AsciiReader<'_> {
    fn scalar(&mut self, ty: Scalar) -> Option<f64> {
        let t = self.tokens.next()?;
        let v = t.parse::<f64>().ok().filter(|v| matches!(ty, Scalar::F32 | Scalar::F64) || v.fract() == 0.0);
        if v.is_none() {
            self.bad = Some(t);
        }
        v
    }
    fn bad_value(&self) -> Option<&str> {
        self.bad
    }
    fn has_more(&mut self) -> bool {
        self.tokens.peek().is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(bytes: &[u8]) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(bytes).unwrap();
        f
    }

    #[test]
    fn ascii_with_extra_elements_and_properties() {
        let text = "ply\nformat ascii 1.0\ncomment x\nelement camera 1\nproperty float fx\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty ushort intensity\nproperty list uchar int idx\nproperty short label\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n500\n1 2 3 255 7 2 0 1 4\n4 5 6 0 9 0 -1\n3 0 1 1\n";
        let f = write(text.as_bytes());
        let p = read_ply(f.path()).unwrap();
        assert_eq!(p.xyz, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(p.intensity, Some(vec![7.0, 9.0]));
        assert_eq!(p.label, Some(vec![4, -1]));
    }

    fn binary(be: bool, n_declared: usize, n_written: usize) -> Vec<u8> {
        let fmt = if be { "binary_big_endian" } else { "binary_little_endian" };
        let mut b = format!("ply\nformat {fmt} 1.0\nelement vertex {n_declared}\nproperty float x\nproperty float y\nproperty float z\nproperty int label\nend_header\n").into_bytes();
        for i in 0..n_written {
            for v in [i as f32, 1.5, -2.0] {
                b.extend(if be { v.to_be_bytes() } else { v.to_le_bytes() });
            }
            b.extend(if be { (i as i32).to_be_bytes() } else { (i as i32).to_le_bytes() });
        }
        b
    }

    #[test]
    fn binary_both_endians() {
        for be in [false, true] {
            let f = write(&binary(be, 3, 3));
            let p = read_ply(f.path()).unwrap();
            assert_eq!(p.xyz[2], [2.0, 1.5, -2.0]);
            assert_eq!(p.label, Some(vec![0, 1, 2]));
            assert!(p.intensity.is_none());
        }
    }

    #[test]
    fn lying_headers_are_errors() {
        let f = write(&binary(false, 5, 3));
        let e = read_ply(f.path()).unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains(&f.path().display().to_string()), "{e}");
        let f = write(&binary(false, 2, 3));
        let e = read_ply(f.path()).unwrap_err().to_string();
        assert!(e.contains("more data"), "{e}");
    }

    /// The fixed-stride decoding (binary, scalars only) and the value-by-value one (a list
    /// property in the vertex) read the same values and refuse the same bad ones.
    #[test]
    fn binary_rows_with_and_without_a_list_property() {
        let file = |list: bool, label: f64, z: f32| {
            let list_line = if list { "property list uchar int idx\n" } else { "" };
            let mut b = format!("ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\nproperty float y\n{list_line}property float z\nproperty ushort intensity\nproperty double label\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n").into_bytes();
            for (i, l) in [(0u16, 3.0), (1, label)] {
                b.extend(f64::from(i).to_le_bytes());
                b.extend(2.5f32.to_le_bytes());
                if list {
                    b.push(2);
                    b.extend(7i32.to_le_bytes());
                    b.extend(8i32.to_le_bytes());
                }
                b.extend(if i == 1 { z } else { -1.0f32 }.to_le_bytes());
                b.extend((100 + i).to_le_bytes());
                b.extend(l.to_le_bytes());
            }
            b.push(1);
            b.extend(0i32.to_le_bytes());
            write(&b)
        };
        for list in [false, true] {
            let f = file(list, -4.0, 6.0);
            let p = read_ply(f.path()).unwrap();
            assert_eq!(p.xyz, vec![[0.0, 2.5, -1.0], [1.0, 2.5, 6.0]], "list {list}");
            assert_eq!(p.intensity, Some(vec![100.0, 101.0]));
            assert_eq!(p.label, Some(vec![3, -4]));
            let e = read_ply(file(list, 1.5, 6.0).path()).unwrap_err().to_string();
            assert!(e.contains("vertex 1 has a non-integer label 1.5"), "{e}");
            let e = read_ply(file(list, 3e10, 6.0).path()).unwrap_err().to_string();
            assert!(e.contains("non-integer label"), "{e}");
            let e = read_ply(file(list, 1.0, f32::INFINITY).path()).unwrap_err().to_string();
            assert!(e.contains("vertex 1 has a non-finite coordinate"), "{e}");
        }
    }

    #[test]
    fn nan_coordinates_are_errors() {
        let f =
            write(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n");
        let e = read_ply(f.path()).unwrap_err().to_string();
        assert!(e.contains("non-finite"), "{e}");
    }
}

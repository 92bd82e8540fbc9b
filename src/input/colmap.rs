//! COLMAP sparse models: `cameras`, `images` and `points3D`, as text (`.txt`) or binary
//! (`.bin`) files in one folder, the layout COLMAP's `model_converter`, its GUI export and
//! pycolmap's `write_text` / `write_binary` produce. COLMAP 3.12 and later also write
//! `rigs` and `frames`; every image still carries its own pose, which is what is read here.
//!
//! Conventions are COLMAP's, kept as they are: an image's pose is `cam_from_world`
//! (`X_C = R(q)·X_W + t`, q = (w, x, y, z)), pixel (0, 0) is the top-left pixel's corner (ours is
//! its centre: see [`Camera::principal_point_centre`]), 2D points are in that pixel frame.
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// COLMAP's camera models: (id, name, number of parameters), as COLMAP 4 defines them.
pub const MODELS: [(i32, &str, usize); 18] = [
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
    (11, "RAD_TAN_THIN_PRISM_FISHEYE", 16),
    (12, "SIMPLE_DIVISION", 4),
    (13, "DIVISION", 5),
    (14, "SIMPLE_FISHEYE", 3),
    (15, "FISHEYE", 4),
    (16, "EUCM", 6),
    (17, "EQUIRECTANGULAR", 2),
];

/// A camera of the model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Camera {
    /// COLMAP's camera id.
    pub id: u32,
    /// Model name (one of [`MODELS`]).
    pub model: &'static str,
    /// Image width, pixels.
    pub width: u64,
    /// Image height, pixels.
    pub height: u64,
    /// The model's parameters in COLMAP's order.
    pub params: Vec<f64>,
}

impl Camera {
    /// The principal point with pixel (0, 0) at the top-left pixel's centre (ours), for the
    /// models whose parameters hold one (all but EQUIRECTANGULAR).
    pub fn principal_point_centre(&self) -> Option<[f64; 2]> {
        let p = &self.params;
        match self.model {
            "EQUIRECTANGULAR" => None,
            "SIMPLE_PINHOLE"
            | "SIMPLE_RADIAL"
            | "RADIAL"
            | "SIMPLE_RADIAL_FISHEYE"
            | "RADIAL_FISHEYE"
            | "SIMPLE_DIVISION"
            | "SIMPLE_FISHEYE" => Some([p[1] - 0.5, p[2] - 0.5]),
            _ => Some([p[2] - 0.5, p[3] - 0.5]),
        }
    }
}

/// A registered image of the model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Image {
    /// COLMAP's image id.
    pub id: u32,
    /// Rotation of `cam_from_world` as a unit quaternion (w, x, y, z).
    pub q_wxyz: [f64; 4],
    /// Translation of `cam_from_world`.
    pub t: [f64; 3],
    /// Its camera.
    pub camera_id: u32,
    /// File name, relative to the image folder.
    pub name: String,
    /// Keypoints: position (COLMAP's pixel frame) and the 3D point they observe.
    #[serde(skip)]
    pub points2d: Vec<([f64; 2], Option<u64>)>,
}

impl Image {
    /// `cam_from_world` as a row-major rotation matrix and translation.
    pub fn cam_from_world(&self) -> ([[f64; 3]; 3], [f64; 3]) {
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            self.q_wxyz[0],
            self.q_wxyz[1],
            self.q_wxyz[2],
            self.q_wxyz[3],
        ));
        let r = q.to_rotation_matrix();
        let m = r.matrix();
        ([[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]], self.t)
    }

    /// The camera centre in the world frame, `−Rᵀ·t`.
    pub fn centre(&self) -> [f64; 3] {
        let (r, t) = self.cam_from_world();
        [0, 1, 2].map(|k| -(r[0][k] * t[0] + r[1][k] * t[1] + r[2][k] * t[2]))
    }
}

/// A 3D point of the model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Point3D {
    /// COLMAP's point id.
    pub id: u64,
    /// Position, world frame.
    pub xyz: [f64; 3],
    /// Colour.
    pub rgb: [u8; 3],
    /// Mean reprojection error, pixels (−1 where COLMAP has none).
    pub error: f64,
    /// Observations: (image id, keypoint index).
    #[serde(skip)]
    pub track: Vec<(u32, u32)>,
}

/// Which files a model was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
    /// `cameras.bin`, `images.bin`, `points3D.bin`.
    Binary,
}

/// A sparse model.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// The folder.
    pub dir: PathBuf,
    /// Text or binary.
    pub encoding: Encoding,
    /// Cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// Images by id.
    pub images: BTreeMap<u32, Image>,
    /// Points in file order.
    pub points: Vec<Point3D>,
}

fn model_of_name(name: &str) -> Option<(&'static str, usize)> {
    MODELS.iter().find(|m| m.1 == name).map(|m| (m.1, m.2))
}

fn model_of_id(id: i32) -> Option<(&'static str, usize)> {
    MODELS.iter().find(|m| m.0 == id).map(|m| (m.1, m.2))
}

/// Reads the model in `dir`: the binary files where `cameras.bin` is there, else the text
/// files. Every image's camera must exist, every quaternion must have a finite, non-zero
/// norm (it is normalised, as COLMAP does), every number must be finite.
pub fn read_model(dir: &Path) -> Result<Model> {
    if !dir.is_dir() {
        return Err(Error::input(dir, "not a folder (a COLMAP model is a folder with cameras, images and points3D files)"));
    }
    let encoding = if dir.join("cameras.bin").is_file() {
        Encoding::Binary
    } else if dir.join("cameras.txt").is_file() {
        Encoding::Text
    } else {
        return Err(Error::input(dir, "no cameras.bin or cameras.txt here: not a COLMAP sparse model"));
    };
    let file = |stem: &str| dir.join(format!("{stem}.{}", if encoding == Encoding::Binary { "bin" } else { "txt" }));
    let (cameras, images, points) = match encoding {
        Encoding::Binary => (binary::cameras(&file("cameras"))?, binary::images(&file("images"))?, binary::points(&file("points3D"))?),
        Encoding::Text => (text::cameras(&file("cameras"))?, text::images(&file("images"))?, text::points(&file("points3D"))?),
    };
    let images_path = file("images");
    for im in images.values() {
        if !cameras.contains_key(&im.camera_id) {
            return Err(Error::input(
                &images_path,
                format!("image {} ({}) uses camera {}, which cameras does not hold", im.id, im.name, im.camera_id),
            ));
        }
    }
    Ok(Model { dir: dir.to_path_buf(), encoding, cameras, images, points })
}

/// Reads the cameras file alone (`cameras.txt` or `cameras.bin`).
pub fn read_cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
    if path.extension().is_some_and(|e| e == "bin") {
        binary::cameras(path)
    } else {
        text::cameras(path)
    }
}

#[allow(clippy::too_many_arguments)]
fn camera(path: &Path, at: &str, id: u32, model: &'static str, count: usize, width: u64, height: u64, params: Vec<f64>) -> Result<Camera> {
    if params.len() != count {
        return Err(Error::input(path, format!("{at}: camera {id}: {model} takes {count} parameters, found {}", params.len())));
    }
    if let Some(v) = params.iter().find(|v| !v.is_finite()) {
        return Err(Error::input(path, format!("{at}: camera {id}: parameter {v} is not finite")));
    }
    if width == 0 || height == 0 || width > 1 << 20 || height > 1 << 20 {
        return Err(Error::input(path, format!("{at}: camera {id}: image size {width}×{height} is not plausible")));
    }
    Ok(Camera { id, model, width, height, params })
}

fn unit_quaternion(path: &Path, at: &str, q: [f64; 4]) -> Result<[f64; 4]> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !n.is_finite() || n < 1e-12 {
        return Err(Error::input(path, format!("{at}: quaternion {q:?} has no direction")));
    }
    Ok(q.map(|v| v / n))
}

fn finite<const N: usize>(path: &Path, at: &str, what: &str, v: [f64; N]) -> Result<[f64; N]> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        Err(Error::input(path, format!("{at}: {what} {v:?} is not finite")))
    }
}

mod text {
    use super::*;

    /// The data lines of a text file with their 1-based line numbers.
    fn lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
        Ok(text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim_start().starts_with('#'))
            .map(|(i, l)| (i + 1, l.split_whitespace().map(str::to_string).collect()))
            .collect())
    }

    fn num<T: std::str::FromStr>(path: &Path, line: usize, s: &str, what: &str) -> Result<T> {
        s.parse().map_err(|_| Error::input(path, format!("line {line}: {what} '{s}' is not a number of the expected kind")))
    }

    pub fn cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
        let mut out = BTreeMap::new();
        for (n, f) in lines(path)?.into_iter().filter(|(_, f)| !f.is_empty()) {
            if f.len() < 4 {
                return Err(Error::input(path, format!("line {n}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")));
            }
            let id: u32 = num(path, n, &f[0], "camera id")?;
            let (model, count) =
                model_of_name(&f[1]).ok_or_else(|| Error::input(path, format!("line {n}: unknown camera model {}", f[1])))?;
            let params = f[4..].iter().map(|s| num::<f64>(path, n, s, "parameter")).collect::<Result<Vec<_>>>()?;
            let c = camera(
                path,
                &format!("line {n}"),
                id,
                model,
                count,
                num(path, n, &f[2], "width")?,
                num(path, n, &f[3], "height")?,
                params,
            )?;
            if out.insert(id, c).is_some() {
                return Err(Error::input(path, format!("line {n}: camera {id} appears twice")));
            }
        }
        Ok(out)
    }

    pub fn images(path: &Path) -> Result<BTreeMap<u32, Image>> {
        let mut out = BTreeMap::new();
        let mut it = lines(path)?.into_iter();
        while let Some((n, f)) = it.next() {
            if f.is_empty() {
                // A blank line stands where an image has no keypoints only after its header.
                continue;
            }
            if f.len() < 10 {
                return Err(Error::input(path, format!("line {n}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")));
            }
            let at = format!("line {n}");
            let id: u32 = num(path, n, &f[0], "image id")?;
            let v = |k: usize| num::<f64>(path, n, &f[k], "pose value");
            let q = unit_quaternion(path, &at, [v(1)?, v(2)?, v(3)?, v(4)?])?;
            let t = finite(path, &at, "translation", [v(5)?, v(6)?, v(7)?])?;
            let camera_id: u32 = num(path, n, &f[8], "camera id")?;
            // A name may hold spaces: the rest of the line (COLMAP's own text reader keeps its
            // first word only, so a model with such names reads back whole only from .bin).
            let name = f[9..].join(" ");
            let mut points2d = Vec::new();
            if let Some((m, p)) = it.next() {
                if p.len() % 3 != 0 {
                    return Err(Error::input(
                        path,
                        format!("line {m}: keypoints come as X Y POINT3D_ID triples, found {} values", p.len()),
                    ));
                }
                for c in p.chunks(3) {
                    let xy = finite(path, &format!("line {m}"), "keypoint", [num(path, m, &c[0], "x")?, num(path, m, &c[1], "y")?])?;
                    let pid: i64 = num(path, m, &c[2], "point id")?;
                    points2d.push((xy, u64::try_from(pid).ok()));
                }
            }
            if out.insert(id, Image { id, q_wxyz: q, t, camera_id, name, points2d }).is_some() {
                return Err(Error::input(path, format!("line {n}: image {id} appears twice")));
            }
        }
        Ok(out)
    }

    pub fn points(path: &Path) -> Result<Vec<Point3D>> {
        let mut out = Vec::new();
        for (n, f) in lines(path)?.into_iter().filter(|(_, f)| !f.is_empty()) {
            if f.len() < 8 || (f.len() - 8) % 2 != 0 {
                return Err(Error::input(
                    path,
                    format!("line {n}: expected POINT3D_ID X Y Z R G B ERROR TRACK[] (image id, keypoint index pairs)"),
                ));
            }
            let at = format!("line {n}");
            let v = |k: usize| num::<f64>(path, n, &f[k], "coordinate");
            let xyz = finite(path, &at, "position", [v(1)?, v(2)?, v(3)?])?;
            let c = |k: usize| num::<u8>(path, n, &f[k], "colour");
            let track = f[8..]
                .chunks(2)
                .map(|p| Ok((num(path, n, &p[0], "image id")?, num(path, n, &p[1], "keypoint index")?)))
                .collect::<Result<Vec<_>>>()?;
            out.push(Point3D {
                id: num(path, n, &f[0], "point id")?,
                xyz,
                rgb: [c(4)?, c(5)?, c(6)?],
                error: num(path, n, &f[7], "error")?,
                track,
            });
        }
        Ok(out)
    }
}

mod binary {
    use super::*;

    /// A little-endian reader over a whole file; errors say where the file ends too soon.
    struct Reader<'a> {
        path: &'a Path,
        b: Vec<u8>,
        at: usize,
    }

    impl<'a> Reader<'a> {
        fn open(path: &'a Path) -> Result<Self> {
            Ok(Self { path, b: std::fs::read(path).map_err(|e| Error::input(path, e))?, at: 0 })
        }
        fn take<const N: usize>(&mut self) -> Result<[u8; N]> {
            let s = self
                .b
                .get(self.at..self.at + N)
                .ok_or_else(|| Error::input(self.path, format!("ends at byte {} inside a record", self.b.len())))?;
            self.at += N;
            Ok(s.try_into().expect("N bytes"))
        }
        fn u32(&mut self) -> Result<u32> {
            self.take().map(u32::from_le_bytes)
        }
        fn i32(&mut self) -> Result<i32> {
            self.take().map(i32::from_le_bytes)
        }
        fn u64(&mut self) -> Result<u64> {
            self.take().map(u64::from_le_bytes)
        }
        fn i64(&mut self) -> Result<i64> {
            self.take().map(i64::from_le_bytes)
        }
        fn f64(&mut self) -> Result<f64> {
            self.take().map(f64::from_le_bytes)
        }
        /// A count of records of at least `min_bytes` each, checked against what is left.
        fn count(&mut self, min_bytes: usize, what: &str) -> Result<usize> {
            let n = self.u64()?;
            let left = (self.b.len() - self.at) as u64;
            if n.saturating_mul(min_bytes as u64) > left {
                return Err(Error::input(
                    self.path,
                    format!("says it holds {n} {what} at byte {}, more than its {left} remaining bytes can", self.at - 8),
                ));
            }
            Ok(n as usize)
        }
        fn name(&mut self) -> Result<String> {
            let end = self.b[self.at..]
                .iter()
                .position(|&c| c == 0)
                .ok_or_else(|| Error::input(self.path, format!("an image name from byte {} has no end", self.at)))?;
            let s = String::from_utf8(self.b[self.at..self.at + end].to_vec())
                .map_err(|_| Error::input(self.path, format!("the image name at byte {} is not UTF-8", self.at)))?;
            self.at += end + 1;
            Ok(s)
        }
        fn done(&self) -> Result<()> {
            if self.at == self.b.len() {
                Ok(())
            } else {
                Err(Error::input(self.path, format!("{} bytes after the last record", self.b.len() - self.at)))
            }
        }
    }

    pub fn cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
        let mut r = Reader::open(path)?;
        let mut out = BTreeMap::new();
        for _ in 0..r.count(24, "cameras")? {
            let at = format!("byte {}", r.at);
            let id = r.u32()?;
            let model_id = r.i32()?;
            let (model, count) =
                model_of_id(model_id).ok_or_else(|| Error::input(path, format!("{at}: camera {id}: unknown model id {model_id}")))?;
            let (w, h) = (r.u64()?, r.u64()?);
            let params = (0..count).map(|_| r.f64()).collect::<Result<Vec<_>>>()?;
            if out.insert(id, camera(path, &at, id, model, count, w, h, params)?).is_some() {
                return Err(Error::input(path, format!("{at}: camera {id} appears twice")));
            }
        }
        r.done()?;
        Ok(out)
    }

    pub fn images(path: &Path) -> Result<BTreeMap<u32, Image>> {
        let mut r = Reader::open(path)?;
        let mut out = BTreeMap::new();
        for _ in 0..r.count(73, "images")? {
            let at = format!("byte {}", r.at);
            let id = r.u32()?;
            let q = unit_quaternion(path, &at, [r.f64()?, r.f64()?, r.f64()?, r.f64()?])?;
            let t = finite(path, &at, "translation", [r.f64()?, r.f64()?, r.f64()?])?;
            let camera_id = r.u32()?;
            let name = r.name()?;
            let n = r.count(24, "keypoints")?;
            let mut points2d = Vec::with_capacity(n);
            for _ in 0..n {
                let xy = finite(path, &at, "keypoint", [r.f64()?, r.f64()?])?;
                points2d.push((xy, u64::try_from(r.i64()?).ok()));
            }
            if out.insert(id, Image { id, q_wxyz: q, t, camera_id, name, points2d }).is_some() {
                return Err(Error::input(path, format!("{at}: image {id} appears twice")));
            }
        }
        r.done()?;
        Ok(out)
    }

    pub fn points(path: &Path) -> Result<Vec<Point3D>> {
        let mut r = Reader::open(path)?;
        let n = r.count(51, "points")?;
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let at = format!("byte {}", r.at);
            let id = r.u64()?;
            let xyz = finite(path, &at, "position", [r.f64()?, r.f64()?, r.f64()?])?;
            let rgb = r.take::<3>()?;
            let error = r.f64()?;
            let len = r.count(8, "track entries")?;
            let track = (0..len).map(|_| Ok((r.u32()?, r.u32()?))).collect::<Result<Vec<_>>>()?;
            out.push(Point3D { id, xyz, rgb, error, track });
        }
        r.done()?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).unwrap();
    }

    fn text_model(dir: &Path) {
        write(
            dir,
            "cameras.txt",
            "# c\n1 OPENCV 640 480 500 510 320.5 240.25 0.01 -0.002 0.0005 0.0003\n2 SIMPLE_PINHOLE 100 80 90 50 40\n",
        );
        write(dir, "images.txt", "# i\n1 0.5 0.5 0.5 0.5 1 2 3 1 a b.jpg\n10.5 20.25 7 30 40 -1\n2 2 0 0 0 0 0 0 2 c.jpg\n\n");
        write(dir, "points3D.txt", "7 1 2 3 10 20 30 0.25 1 0\n");
    }

    #[test]
    fn text_models_read_with_their_conventions() {
        let d = tempfile::tempdir().unwrap();
        text_model(d.path());
        let m = read_model(d.path()).unwrap();
        assert_eq!(m.encoding, Encoding::Text);
        assert_eq!(m.cameras[&1].params.len(), 8);
        assert_eq!(m.cameras[&1].principal_point_centre(), Some([320.0, 239.75]));
        assert_eq!(m.cameras[&2].principal_point_centre(), Some([49.5, 39.5]));
        let a = &m.images[&1];
        assert_eq!(
            (a.name.as_str(), a.camera_id, a.points2d.clone()),
            ("a b.jpg", 1, vec![([10.5, 20.25], Some(7)), ([30.0, 40.0], None)])
        );
        // (0.5, 0.5, 0.5, 0.5) turns x → y → z → x: the world's x axis is the camera's y.
        let (r, _) = a.cam_from_world();
        assert!((r[1][0] - 1.0).abs() < 1e-15 && (r[2][1] - 1.0).abs() < 1e-15 && (r[0][2] - 1.0).abs() < 1e-15);
        // A quaternion of norm 2 is normalised, as COLMAP does.
        assert_eq!(m.images[&2].q_wxyz, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(m.points[0].track, vec![(1, 0)]);
    }

    #[test]
    fn bad_models_say_which_file_and_why() {
        let d = tempfile::tempdir().unwrap();
        assert!(read_model(d.path()).unwrap_err().to_string().contains("not a COLMAP sparse model"));
        text_model(d.path());
        write(d.path(), "cameras.txt", "1 OPENCV 640 480 500 510 320.5\n2 SIMPLE_PINHOLE 100 80 90 50 40\n");
        let e = read_model(d.path()).unwrap_err().to_string();
        assert!(e.contains("cameras.txt") && e.contains("OPENCV takes 8 parameters, found 3"), "{e}");
        write(d.path(), "cameras.txt", "2 SIMPLE_PINHOLE 100 80 90 50 40\n");
        let e = read_model(d.path()).unwrap_err().to_string();
        assert!(e.contains("images.txt") && e.contains("uses camera 1"), "{e}");
        write(d.path(), "cameras.txt", "2 WEIRD 100 80 90 50 40\n");
        assert!(read_model(d.path()).unwrap_err().to_string().contains("unknown camera model WEIRD"));
        let b = d.path().join("b");
        std::fs::create_dir(&b).unwrap();
        // One camera announced, half a record there.
        std::fs::write(b.join("cameras.bin"), [1u8, 0, 0, 0, 0, 0, 0, 0, 1, 0]).unwrap();
        let e = read_model(&b).unwrap_err().to_string();
        assert!(e.contains("cameras.bin") && e.contains("holds 1 cameras"), "{e}");
        std::fs::write(b.join("cameras.bin"), [255u8; 8]).unwrap();
        assert!(read_model(&b).unwrap_err().to_string().contains("remaining bytes"));
    }
}

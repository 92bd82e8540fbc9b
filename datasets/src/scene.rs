//! Analytic indoor scenes in the room frame (floor at z = 0, room spanning [0, W]×[0, D]):
//! walls, floor and ceiling, furniture and a column (occluders), ceiling lights and cooling
//! panels, pipes along a wall, a radiator and a low-emissivity board. Exact ray casting and
//! area-weighted surface sampling for the ground truth.
use crate::rng::Rng;

/// Synthetic labels (DESIGN §7).
pub mod label {
    /// Wall.
    pub const WALL: i32 = 1;
    /// Floor.
    pub const FLOOR: i32 = 2;
    /// Ceiling.
    pub const CEILING: i32 = 3;
    /// Furniture.
    pub const FURNITURE: i32 = 4;
    /// Column.
    pub const COLUMN: i32 = 5;
    /// Radiator.
    pub const RADIATOR: i32 = 6;
    /// Low-emissivity board.
    pub const BOARD: i32 = 7;
    /// Ceiling light.
    pub const LIGHT: i32 = 8;
    /// Cooling panel.
    pub const COOLING_PANEL: i32 = 9;
    /// Pipe.
    pub const PIPE: i32 = 10;
    /// Calibration target: retro-reflective (high LiDAR intensity), heated, white.
    pub const TARGET: i32 = 11;
}

/// Hits closer than this along a ray are ignored (self-intersection guard), metres.
const RAY_EPSILON: f64 = 1e-6;

/// An axis-aligned shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A two-sided rectangle in the plane `x[axis] = pos`, spanning `lo..hi` in the other two
    /// coordinates (in increasing axis order).
    Rect {
        /// Normal axis (0, 1, 2).
        axis: usize,
        /// Plane position.
        pos: f64,
        /// Lower corner in the other two coordinates.
        lo: [f64; 2],
        /// Upper corner.
        hi: [f64; 2],
    },
    /// A solid box.
    Cuboid {
        /// Lower corner.
        min: [f64; 3],
        /// Upper corner.
        max: [f64; 3],
    },
    /// A solid cylinder along `axis` with its centre line at `centre` (the other two coordinates).
    Cylinder {
        /// Axis (0, 1, 2).
        axis: usize,
        /// Centre in the other two coordinates.
        centre: [f64; 2],
        /// Radius.
        radius: f64,
        /// Extent along the axis.
        span: [f64; 2],
    },
}

/// Temperature of a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TempField {
    /// Constant, °C.
    Const(f64),
    /// `base + gradient · (p − origin)`, °C.
    Linear {
        /// °C at `origin`.
        base: f64,
        /// K per metre along x, y, z.
        gradient: [f64; 3],
        /// Reference point.
        origin: [f64; 3],
    },
}

impl TempField {
    /// °C at `p`.
    pub fn at(&self, p: [f64; 3]) -> f64 {
        match self {
            TempField::Const(t) => *t,
            TempField::Linear { base, gradient, origin } => base + (0..3).map(|k| gradient[k] * (p[k] - origin[k])).sum::<f64>(),
        }
    }
}

/// Surface properties.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Semantic label.
    pub label: i32,
    /// Emissivity.
    pub emissivity: f64,
    /// Albedo, linear 0..1 per channel.
    pub colour: [f64; 3],
    /// Surface temperature.
    pub temperature: TempField,
}

/// An object of the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Geometry.
    pub shape: Shape,
    /// Material.
    pub material: Material,
    /// Element id (hot/cold building element) or None.
    pub element: Option<usize>,
}

/// A building element of the ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct ElementInfo {
    /// "hot" or "cold".
    pub kind: &'static str,
    /// What it is (light, cooling_panel, pipe_supply, pipe_return, radiator).
    pub what: &'static str,
}

/// A room scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Room size W, D, H.
    pub dims: [f64; 3],
    /// Objects.
    pub objects: Vec<Object>,
    /// Elements, indexed by `Object::element`.
    pub elements: Vec<ElementInfo>,
    /// Tripod position: the LiDAR origin at the reference pose, room frame.
    pub tripod: [f64; 3],
    /// Rotation of the station's world frame about z, radians.
    pub heading: f64,
    /// Mean wall temperature, °C.
    pub wall_temp_c: f64,
    /// Reflected apparent temperature, °C.
    pub reflected_temp_c: f64,
    /// Relative humidity, fraction.
    pub relative_humidity: f64,
}

/// A ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub t: f64,
    /// Object index.
    pub object: usize,
    /// Unit surface normal (facing the ray origin side not guaranteed).
    pub normal: [f64; 3],
}

fn others(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

impl Shape {
    /// Nearest intersection with a ray (unit direction `d`) beyond [`RAY_EPSILON`].
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3])> {
        match *self {
            Shape::Rect { axis, pos, lo, hi } => {
                if d[axis].abs() < 1e-15 {
                    return None;
                }
                let t = (pos - o[axis]) / d[axis];
                if t <= RAY_EPSILON {
                    return None;
                }
                let (a, b) = others(axis);
                let (pa, pb) = (o[a] + t * d[a], o[b] + t * d[b]);
                if pa < lo[0] || pa > hi[0] || pb < lo[1] || pb > hi[1] {
                    return None;
                }
                let mut n = [0.0; 3];
                n[axis] = 1.0;
                Some((t, n))
            }
            Shape::Cuboid { min, max } => {
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut axis0 = 0;
                for k in 0..3 {
                    if d[k].abs() < 1e-15 {
                        if o[k] < min[k] || o[k] > max[k] {
                            return None;
                        }
                        continue;
                    }
                    let (mut a, mut b) = ((min[k] - o[k]) / d[k], (max[k] - o[k]) / d[k]);
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                    }
                    if a > t0 {
                        t0 = a;
                        axis0 = k;
                    }
                    t1 = t1.min(b);
                }
                if t0 > t1 || t0 <= RAY_EPSILON {
                    return None;
                }
                let mut n = [0.0; 3];
                n[axis0] = 1.0;
                Some((t0, n))
            }
            Shape::Cylinder { axis, centre, radius, span } => {
                let (a, b) = others(axis);
                let (oa, ob) = (o[a] - centre[0], o[b] - centre[1]);
                let qa = d[a] * d[a] + d[b] * d[b];
                let mut best: Option<(f64, [f64; 3])> = None;
                if qa > 1e-15 {
                    let qb = 2.0 * (oa * d[a] + ob * d[b]);
                    let qc = oa * oa + ob * ob - radius * radius;
                    let disc = qb * qb - 4.0 * qa * qc;
                    if disc >= 0.0 {
                        let s = disc.sqrt();
                        for t in [(-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)] {
                            let along = o[axis] + t * d[axis];
                            if t > RAY_EPSILON && along >= span[0] && along <= span[1] {
                                let mut n = [0.0; 3];
                                n[a] = (oa + t * d[a]) / radius;
                                n[b] = (ob + t * d[b]) / radius;
                                best = Some((t, n));
                                break;
                            }
                        }
                    }
                }
                if d[axis].abs() > 1e-15 {
                    for cap in span {
                        let t = (cap - o[axis]) / d[axis];
                        if t > RAY_EPSILON && best.is_none_or(|(bt, _)| t < bt) {
                            let (pa, pb) = (oa + t * d[a], ob + t * d[b]);
                            if pa * pa + pb * pb <= radius * radius {
                                let mut n = [0.0; 3];
                                n[axis] = 1.0;
                                best = Some((t, n));
                            }
                        }
                    }
                }
                best
            }
        }
    }

    /// Points on the surface on a grid of about `step` metres, each with its area (m²).
    pub fn surface_samples(&self, step: f64) -> Vec<([f64; 3], f64)> {
        let grid = |len: f64| ((len / step).ceil().max(1.0)) as usize;
        let rect = |axis: usize, pos: f64, lo: [f64; 2], hi: [f64; 2], out: &mut Vec<([f64; 3], f64)>| {
            let (a, b) = others(axis);
            let (na, nb) = (grid(hi[0] - lo[0]), grid(hi[1] - lo[1]));
            let (sa, sb) = ((hi[0] - lo[0]) / na as f64, (hi[1] - lo[1]) / nb as f64);
            for i in 0..na {
                for j in 0..nb {
                    let mut p = [0.0; 3];
                    p[axis] = pos;
                    p[a] = lo[0] + (i as f64 + 0.5) * sa;
                    p[b] = lo[1] + (j as f64 + 0.5) * sb;
                    out.push((p, sa * sb));
                }
            }
        };
        let mut out = Vec::new();
        match *self {
            Shape::Rect { axis, pos, lo, hi } => rect(axis, pos, lo, hi, &mut out),
            Shape::Cuboid { min, max } => {
                for axis in 0..3 {
                    let (a, b) = others(axis);
                    for pos in [min[axis], max[axis]] {
                        rect(axis, pos, [min[a], min[b]], [max[a], max[b]], &mut out);
                    }
                }
            }
            Shape::Cylinder { axis, centre, radius, span } => {
                let (a, b) = others(axis);
                let na = grid(std::f64::consts::TAU * radius);
                let nl = grid(span[1] - span[0]);
                let (sa, sl) = (std::f64::consts::TAU / na as f64, (span[1] - span[0]) / nl as f64);
                for i in 0..na {
                    let ang = (i as f64 + 0.5) * sa;
                    for j in 0..nl {
                        let mut p = [0.0; 3];
                        p[a] = centre[0] + radius * ang.cos();
                        p[b] = centre[1] + radius * ang.sin();
                        p[axis] = span[0] + (j as f64 + 0.5) * sl;
                        out.push((p, radius * sa * sl));
                    }
                }
                // Caps, sampled on a square grid clipped to the disc.
                let n = grid(2.0 * radius);
                let s = 2.0 * radius / n as f64;
                for cap in span {
                    for i in 0..n {
                        for j in 0..n {
                            let (ua, ub) = (-radius + (i as f64 + 0.5) * s, -radius + (j as f64 + 0.5) * s);
                            if ua * ua + ub * ub <= radius * radius {
                                let mut p = [0.0; 3];
                                p[a] = centre[0] + ua;
                                p[b] = centre[1] + ub;
                                p[axis] = cap;
                                out.push((p, s * s));
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

impl Scene {
    /// Nearest hit of a ray from `o` along unit `d`.
    pub fn cast(&self, o: [f64; 3], d: [f64; 3]) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for (i, obj) in self.objects.iter().enumerate() {
            if let Some((t, normal)) = obj.shape.intersect(o, d) {
                if best.is_none_or(|b| t < b.t) {
                    best = Some(Hit { t, object: i, normal });
                }
            }
        }
        best
    }

    /// True when the segment from `from` to `to` first meets the scene within `tol` of `to`.
    pub fn sees(&self, from: [f64; 3], to: [f64; 3], tol: f64) -> bool {
        let v = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        let dist = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if dist < 1e-9 {
            return true;
        }
        let d = [v[0] / dist, v[1] / dist, v[2] / dist];
        match self.cast(from, d) {
            Some(h) => h.t >= dist - tol,
            None => true,
        }
    }

    /// Generates a room from `rng`: size, occluders, elements and temperatures.
    pub fn generate(rng: &mut Rng, emissivity: f64, board_emissivity: f64) -> Scene {
        let (w, d, h) = (rng.range(5.0, 8.5), rng.range(6.0, 10.0), rng.range(2.8, 3.4));
        let wall_t = rng.range(19.0, 22.5);
        let tripod = [rng.range(0.4, 0.6) * w, rng.range(0.4, 0.6) * d, rng.range(1.35, 1.6)];
        let mut objects = Vec::new();
        let mut elements = Vec::new();
        let mat = |label: i32, colour: [f64; 3], temperature: TempField| Material { label, emissivity, colour, temperature };
        let wall_field =
            |offset: f64| TempField::Linear { base: wall_t + offset, gradient: [0.05, -0.04, 0.45], origin: [w / 2.0, d / 2.0, h / 2.0] };
        // Shell: floor, ceiling, four walls (the y = 0 wall is an outside wall, a little colder).
        objects.push(Object {
            shape: Shape::Rect { axis: 2, pos: 0.0, lo: [0.0, 0.0], hi: [w, d] },
            material: mat(label::FLOOR, [0.45, 0.33, 0.22], wall_field(-0.8)),
            element: None,
        });
        objects.push(Object {
            shape: Shape::Rect { axis: 2, pos: h, lo: [0.0, 0.0], hi: [w, d] },
            material: mat(label::CEILING, [0.92, 0.92, 0.9], wall_field(0.3)),
            element: None,
        });
        for (axis, pos, off) in [(1, 0.0, -1.2), (1, d, 0.2), (0, 0.0, 0.0), (0, w, 0.1)] {
            let hi = if axis == 1 { [w, h] } else { [d, h] };
            objects.push(Object {
                shape: Shape::Rect { axis, pos, lo: [0.0, 0.0], hi },
                material: mat(label::WALL, [0.8, 0.78, 0.74], wall_field(off)),
                element: None,
            });
        }
        let far_from_tripod = |x: f64, y: f64, r: f64| ((x - tripod[0]).powi(2) + (y - tripod[1]).powi(2)).sqrt() > r;
        // Column: free-standing, between the tripod and a wall.
        let (cx, cy) = loop {
            let (x, y) = (rng.range(0.8, w - 0.8), rng.range(0.8, d - 0.8));
            if far_from_tripod(x, y, 1.3) {
                break (x, y);
            }
        };
        objects.push(Object {
            shape: Shape::Cylinder { axis: 2, centre: [cx, cy], radius: rng.range(0.18, 0.26), span: [0.0, h] },
            material: mat(label::COLUMN, [0.62, 0.62, 0.6], TempField::Const(wall_t - 0.3)),
            element: None,
        });
        // Furniture: desks and cabinets.
        let n_furniture = rng.int(2, 4);
        let mut placed = 0;
        while placed < n_furniture {
            let cabinet = rng.unit() < 0.4;
            let (sx, sy, sz) = if cabinet { (0.5, 0.45, rng.range(1.6, 2.0)) } else { (rng.range(1.2, 1.6), 0.7, 0.75) };
            let (x, y) = (rng.range(0.3, w - 0.3 - sx), rng.range(0.3, d - 0.3 - sy));
            if !far_from_tripod(x + sx / 2.0, y + sy / 2.0, 1.2)
                || ((x + sx / 2.0 - cx).abs() < sx / 2.0 + 0.4 && (y + sy / 2.0 - cy).abs() < sy / 2.0 + 0.4)
            {
                continue;
            }
            objects.push(Object {
                shape: Shape::Cuboid { min: [x, y, 0.0], max: [x + sx, y + sy, sz] },
                material: mat(label::FURNITURE, [0.55, 0.4, 0.25], TempField::Const(wall_t + 0.4)),
                element: None,
            });
            placed += 1;
        }
        // Ceiling: a grid of slots; lights hot, cooling panels cold.
        let (gx, gy) = (((w - 1.0) / 1.8).floor().max(2.0) as usize, ((d - 1.0) / 1.8).floor().max(2.0) as usize);
        let mut slots: Vec<(f64, f64)> = Vec::new();
        for i in 0..gx {
            for j in 0..gy {
                slots.push((0.5 + (i as f64 + 0.5) * (w - 1.0) / gx as f64, 0.5 + (j as f64 + 0.5) * (d - 1.0) / gy as f64));
            }
        }
        for (k, (x, y)) in slots.iter().enumerate() {
            let light = k % 3 != 1;
            if rng.unit() < 0.25 {
                continue;
            }
            let (sx, sy, t, what) =
                if light { (0.6, 0.6, rng.range(33.0, 45.0), "light") } else { (1.2, 0.6, wall_t - rng.range(4.0, 6.0), "cooling_panel") };
            let thick = if light { 0.05 } else { 0.04 };
            elements.push(ElementInfo { kind: if light { "hot" } else { "cold" }, what });
            objects.push(Object {
                shape: Shape::Cuboid { min: [x - sx / 2.0, y - sy / 2.0, h - 0.01 - thick], max: [x + sx / 2.0, y + sy / 2.0, h - 0.01] },
                material: mat(
                    if light { label::LIGHT } else { label::COOLING_PANEL },
                    if light { [0.98, 0.96, 0.85] } else { [0.9, 0.9, 0.92] },
                    TempField::Const(t),
                ),
                element: Some(elements.len() - 1),
            });
        }
        // Chilled-water pipes along the x = w wall below the ceiling.
        for (k, (dz, t, what)) in [(0.25, wall_t - 11.0, "pipe_supply"), (0.36, wall_t - 7.0, "pipe_return")].into_iter().enumerate() {
            elements.push(ElementInfo { kind: "cold", what });
            objects.push(Object {
                shape: Shape::Cylinder { axis: 1, centre: [w - 0.12 - 0.02 * k as f64, h - dz], radius: 0.03, span: [0.6, d - 0.6] },
                material: mat(label::PIPE, [0.7, 0.7, 0.72], TempField::Const(t)),
                element: Some(elements.len() - 1),
            });
        }
        // Radiator on the outside wall (y = 0), under where a window would be.
        let rx = rng.range(0.8, w - 1.8);
        elements.push(ElementInfo { kind: "hot", what: "radiator" });
        objects.push(Object {
            shape: Shape::Cuboid { min: [rx, 0.05, 0.15], max: [rx + 1.0, 0.15, 0.75] },
            material: mat(label::RADIATOR, [0.95, 0.95, 0.95], TempField::Const(rng.range(45.0, 55.0))),
            element: Some(elements.len() - 1),
        });
        // Low-emissivity board on the x = 0 wall: reads wrong unless its emissivity is applied.
        let by = rng.range(0.8, d - 2.0);
        objects.push(Object {
            shape: Shape::Cuboid { min: [0.0, by, 1.0], max: [0.02, by + 1.2, 1.9] },
            material: Material {
                label: label::BOARD,
                emissivity: board_emissivity,
                colour: [0.2, 0.35, 0.25],
                temperature: TempField::Const(wall_t + 0.6),
            },
            element: None,
        });
        Scene {
            dims: [w, d, h],
            objects,
            elements,
            tripod,
            heading: rng.range(-0.6, 0.6),
            wall_temp_c: wall_t,
            reflected_temp_c: wall_t + rng.range(-0.5, 0.5),
            relative_humidity: rng.range(0.35, 0.65),
        }
    }
}

impl Scene {
    /// Adds `n` calibration targets (square, `side` metres, 3 mm in front of a wall, heated
    /// `heat_k` above the wall, white, retro-reflective) where the tripod sees their centre,
    /// between 0.9 m and 0.6 m below the ceiling; returns their centres (room frame).
    pub fn add_targets(&mut self, n: usize, side: f64, heat_k: f64, emissivity: f64, rng: &mut Rng) -> Vec<[f64; 3]> {
        let [w, d, h] = self.dims;
        let mut centres: Vec<[f64; 3]> = Vec::new();
        let mut tries = 0;
        while centres.len() < n && tries < 100 * n.max(1) {
            tries += 1;
            let wall = rng.int(0, 3);
            let z = rng.range(0.9, h - 0.6);
            let (axis, pos, along) = match wall {
                0 => (1, 0.003, rng.range(0.4, w - 0.4)),
                1 => (1, d - 0.003, rng.range(0.4, w - 0.4)),
                2 => (0, 0.003, rng.range(0.4, d - 0.4)),
                _ => (0, w - 0.003, rng.range(0.4, d - 0.4)),
            };
            let c = if axis == 1 { [along, pos, z] } else { [pos, along, z] };
            // Apart from each other, seen by the tripod (not behind furniture, the column or
            // inside the board).
            if centres.iter().any(|q| (0..3).map(|k| (q[k] - c[k]).powi(2)).sum::<f64>() < 0.8f64.powi(2)) {
                continue;
            }
            let half = side / 2.0;
            let (lo, hi) = if axis == 1 {
                ([c[0] - half, z - half], [c[0] + half, z + half])
            } else {
                ([c[1] - half, z - half], [c[1] + half, z + half])
            };
            let object = Object {
                shape: Shape::Rect { axis, pos, lo, hi },
                material: Material {
                    label: label::TARGET,
                    emissivity,
                    colour: [1.0, 1.0, 1.0],
                    temperature: TempField::Const(self.wall_temp_c + heat_k),
                },
                element: None,
            };
            self.objects.push(object);
            let oi = self.objects.len() - 1;
            let corners_seen = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0), (0.0, 0.0)].iter().all(|(a, b)| {
                let mut p = c;
                let (i, j) = if axis == 1 { (0, 2) } else { (1, 2) };
                p[i] += a * half * 0.9;
                p[j] += b * half * 0.9;
                self.cast_hits_object(&p, oi) && self.sees(self.tripod, p, 0.01)
            });
            if corners_seen {
                centres.push(c);
            } else {
                self.objects.pop();
            }
        }
        centres
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_the_nearest_surface() {
        let mut rng = Rng::new(3);
        let s = Scene::generate(&mut rng, 0.93, 0.5);
        // Straight up from the tripod meets the ceiling or an element under it.
        let h = s.cast(s.tripod, [0.0, 0.0, 1.0]).unwrap();
        assert!(h.t <= s.dims[2] - s.tripod[2] + 1e-9 && h.t > s.dims[2] - s.tripod[2] - 0.1);
        // Every direction hits something (the room is closed).
        for i in 0..200 {
            let a = i as f64 * 0.1;
            let d = [a.cos() * 0.6, a.sin() * 0.6, (i as f64 / 100.0) - 1.0];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!(s.cast(s.tripod, [d[0] / n, d[1] / n, d[2] / n]).is_some());
        }
    }

    #[test]
    fn cylinder_samples_have_its_area() {
        let c = Shape::Cylinder { axis: 1, centre: [0.0, 0.0], radius: 0.1, span: [0.0, 2.0] };
        let area: f64 = c.surface_samples(0.01).iter().map(|s| s.1).sum();
        let exact = std::f64::consts::TAU * 0.1 * 2.0 + 2.0 * std::f64::consts::PI * 0.01;
        assert!((area / exact - 1.0).abs() < 0.02, "{area} vs {exact}");
    }
}

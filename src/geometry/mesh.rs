//! Triangle surfaces: STL import and export, the closed-and-oriented check, and the signed
//! distance to a mesh.
//!
//! ## Import
//!
//! Binary STL and ASCII STL are read by `stl_io`. An ASCII file may hold several
//! `solid NAME ... endsolid` blocks, one per patch; `stl_io` reads one solid, so the text is split
//! at the `solid` keywords and each block is read on its own, its triangles labelled `NAME`. A
//! binary file (no names) is one patch named after the file stem. Coordinates are scaled by the
//! unit (mm, m, um) to metres. Vertices are merged when their file coordinates are bitwise equal
//! (as written by the exporting program), also across solids and files.
//!
//! ## Closed and consistently oriented
//!
//! The fluid surface must bound a volume: every undirected edge is shared by exactly two
//! triangles (no open edge, no non-manifold edge), the two traverse it in opposite directions
//! (consistent orientation), and the enclosed signed volume
//! `V = Σ_t v0 · (v1 × v2) / 6` (divergence theorem) is positive (normals point out of the fluid).
//!
//! ## Signed distance
//!
//! `|d|` is the distance to the nearest triangle (closest point on a triangle: Ericson,
//! "Real-Time Collision Detection" §5.1.5), found through a bounding-volume hierarchy (median
//! split on the longest axis, leaves of ≤ 4 triangles, nearer child first, pruned by the box
//! distance). The sign is that of `(p - q) · n` with `n` the angle-weighted pseudo-normal of the
//! nearest feature of the nearest triangle (face normal, the sum of the two face normals at an
//! edge, the angle-weighted vertex normal; Bærentzen & Aanæs, IEEE TVCG 11 (2005) 243), which is
//! exact for a closed, consistently oriented surface. The patch is the nearest triangle's.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use super::GeometryError;
use super::config::StlUnit;
use super::sdf::{Aabb, PatchId, Sample};
use crate::Vec3;

/// A triangle surface in metres, each triangle labelled with a patch.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    pub vertices_m: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub triangle_patch: Vec<PatchId>,
    pub patch_names: Vec<String>,
}

/// Reads an STL file (ASCII, possibly multi-solid, or binary) in `unit`, merges vertices and
/// checks that the surface is closed and consistently, outwardly oriented.
pub fn read_stl(path: &Path, unit: StlUnit) -> Result<Mesh, GeometryError> {
    let mut mesh = Mesh::default();
    let mut merge = VertexMerge::default();
    read_into(path, unit, None, &mut mesh, &mut merge)?;
    mesh.check_closed(&path.display().to_string())?;
    Ok(mesh)
}

/// Vertex merging by the bit pattern of the file coordinates.
#[derive(Default)]
pub(crate) struct VertexMerge {
    index: HashMap<[u32; 3], u32>,
}

/// Appends the triangles of one STL file to `mesh`; with `patch` set every triangle gets that
/// patch, otherwise the ASCII solid names (or the file stem for binary) name the patches.
pub(crate) fn read_into(path: &Path, unit: StlUnit, patch: Option<&str>, mesh: &mut Mesh, merge: &mut VertexMerge) -> Result<(), GeometryError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| GeometryError::Io { file: file.clone(), source: e })?;
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "wall".into());
    let is_binary = bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        bytes.len() == 84 + 50 * n
    };
    let mut blocks: Vec<(String, &[u8])> = Vec::new();
    if is_binary {
        blocks.push((patch.unwrap_or(&stem).to_string(), &bytes[..]));
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| GeometryError::Stl { file: file.clone(), problem: "neither a binary STL (size != 84 + 50 n) nor UTF-8 ASCII STL text".into() })?;
        // Split at each line starting with `solid`.
        let mut starts = Vec::new();
        let mut offset = 0;
        for line in text.split_inclusive('\n') {
            let t = line.trim();
            if t == "solid" || t.starts_with("solid ") || t.starts_with("solid\t") {
                starts.push(offset);
            }
            offset += line.len();
        }
        if starts.is_empty() {
            return Err(GeometryError::Stl { file, problem: "no `solid` keyword: not an ASCII STL".into() });
        }
        for (i, &s) in starts.iter().enumerate() {
            let e = starts.get(i + 1).copied().unwrap_or(text.len());
            let block = &text[s..e];
            let first = block.lines().next().unwrap_or("");
            let name = first.trim_start().strip_prefix("solid").unwrap_or("").trim();
            let name = if name.is_empty() { stem.clone() } else { name.to_string() };
            blocks.push((patch.map(str::to_string).unwrap_or(name), block.as_bytes()));
        }
    }
    let scale = unit.to_m();
    for (name, block) in blocks {
        let pid = match mesh.patch_names.iter().position(|n| *n == name) {
            Some(i) => i,
            None if mesh.patch_names.len() >= PatchId::MAX as usize - 1 => {
                return Err(GeometryError::Stl { file, problem: format!("more than {} solids (patches)", PatchId::MAX - 1) });
            }
            None => {
                mesh.patch_names.push(name.clone());
                mesh.patch_names.len() - 1
            }
        } as PatchId;
        let mut cursor = std::io::Cursor::new(block);
        let reader = stl_io::create_stl_reader(&mut cursor)
            .map_err(|e| GeometryError::Stl { file: file.clone(), problem: format!("solid '{name}': {e}") })?;
        for t in reader {
            let t = t.map_err(|e| GeometryError::Stl { file: file.clone(), problem: format!("solid '{name}': {e}") })?;
            let mut tri = [0u32; 3];
            for (k, v) in t.vertices.iter().enumerate() {
                if !v.0.iter().all(|c| c.is_finite()) {
                    return Err(GeometryError::Stl { file: file.clone(), problem: format!("solid '{name}': non-finite vertex {:?}", v.0) });
                }
                let key = v.0.map(f32::to_bits);
                let next = mesh.vertices_m.len() as u32;
                let id = *merge.index.entry(key).or_insert(next);
                if id == next {
                    mesh.vertices_m.push(Vec3::new(v.0[0] as f64, v.0[1] as f64, v.0[2] as f64) * scale);
                }
                tri[k] = id;
            }
            mesh.triangles.push(tri);
            mesh.triangle_patch.push(pid);
        }
    }
    Ok(())
}

impl Mesh {
    /// Merges vertices closer than `tolerance_m` (each to the first vertex within the tolerance,
    /// found through a hash grid of that cell size) and drops triangles that collapse; returns
    /// the number of vertices merged away. Unused vertices are kept (they touch no triangle).
    pub fn weld(&mut self, tolerance_m: f64) -> usize {
        if tolerance_m.is_nan() || tolerance_m <= 0.0 || self.vertices_m.is_empty() {
            return 0;
        }
        let cell = |v: &Vec3| (v / tolerance_m).map(|c| c.floor() as i64);
        let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
        let mut remap: Vec<u32> = Vec::with_capacity(self.vertices_m.len());
        let mut merged = 0;
        for (i, v) in self.vertices_m.iter().enumerate() {
            let c = cell(v);
            let mut target = i as u32;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = grid.get(&(c.x + dx, c.y + dy, c.z + dz)) {
                            for &r in list {
                                if (self.vertices_m[r as usize] - v).norm() <= tolerance_m {
                                    target = r;
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            if target == i as u32 {
                grid.entry((c.x, c.y, c.z)).or_default().push(target);
            } else {
                merged += 1;
            }
            remap.push(target);
        }
        let mut triangles = Vec::with_capacity(self.triangles.len());
        let mut patches = Vec::with_capacity(self.triangles.len());
        for (t, &p) in self.triangles.iter().zip(&self.triangle_patch) {
            let t = t.map(|i| remap[i as usize]);
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                triangles.push(t);
                patches.push(p);
            }
        }
        self.triangles = triangles;
        self.triangle_patch = patches;
        merged
    }

    /// Enclosed signed volume `Σ v0·(v1×v2)/6`, m³ (positive for outward normals).
    pub fn signed_volume_m3(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices_m[i as usize]);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// Bounding box of the vertices.
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::new(Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        for v in &self.vertices_m {
            b.min = b.min.inf(v);
            b.max = b.max.sup(v);
        }
        b
    }

    /// Surface area per patch, m².
    pub fn patch_areas_m2(&self) -> Vec<f64> {
        let mut a = vec![0.0; self.patch_names.len()];
        for (t, &p) in self.triangles.iter().zip(&self.triangle_patch) {
            let [v0, v1, v2] = t.map(|i| self.vertices_m[i as usize]);
            a[p as usize] += 0.5 * (v1 - v0).cross(&(v2 - v0)).norm();
        }
        a
    }

    /// Checks that the surface is closed, manifold, consistently oriented and outward (see the
    /// module doc); `file` names the source in the error.
    pub fn check_closed(&self, file: &str) -> Result<(), GeometryError> {
        if self.triangles.is_empty() {
            return Err(GeometryError::Stl { file: file.into(), problem: "no triangles".into() });
        }
        let mm = |i: u32| {
            let v = self.vertices_m[i as usize] * 1e3;
            format!("({:.4}, {:.4}, {:.4}) mm", v.x, v.y, v.z)
        };
        for t in &self.triangles {
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                return Err(GeometryError::Stl { file: file.into(), problem: format!("degenerate triangle with a repeated vertex at {}", mm(t[0])) });
            }
        }
        // (lo, hi) -> (uses, uses traversed lo->hi)
        let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(self.triangles.len() * 3 / 2);
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_insert((0, 0));
                e.0 += 1;
                e.1 += u32::from(a < b);
            }
        }
        let (mut open, mut nonmanifold, mut misoriented) = (Vec::new(), Vec::new(), Vec::new());
        for (&(a, b), &(uses, forward)) in &edges {
            match uses {
                1 => open.push((a, b)),
                2 if forward != 1 => misoriented.push((a, b)),
                2 => {}
                _ => nonmanifold.push((a, b)),
            }
        }
        let example = |v: &mut Vec<(u32, u32)>| {
            v.sort_unstable();
            let (a, b) = v[0];
            format!("e.g. the edge from {} to {}", mm(a), mm(b))
        };
        if !open.is_empty() {
            return Err(GeometryError::Stl {
                file: file.into(),
                problem: format!("the surface is not closed: {} open edges (used by one triangle only), {}", open.len(), example(&mut open)),
            });
        }
        if !nonmanifold.is_empty() {
            return Err(GeometryError::Stl {
                file: file.into(),
                problem: format!("{} non-manifold edges (shared by more than two triangles), {}", nonmanifold.len(), example(&mut nonmanifold)),
            });
        }
        if !misoriented.is_empty() {
            return Err(GeometryError::Stl {
                file: file.into(),
                problem: format!(
                    "inconsistent orientation: {} edges traversed in the same direction by both their triangles (a flipped triangle), {}",
                    misoriented.len(),
                    example(&mut misoriented)
                ),
            });
        }
        let v = self.signed_volume_m3();
        if v.is_nan() || v <= 0.0 {
            return Err(GeometryError::Stl {
                file: file.into(),
                problem: format!("enclosed signed volume {:.6e} mm^3 is not positive: the normals point into the fluid (expected outward)", v * 1e9),
            });
        }
        Ok(())
    }

    /// Writes an ASCII STL with one `solid NAME` per patch, coordinates in metres.
    pub fn write_ascii_multi_solid(&self, path: &Path) -> Result<(), GeometryError> {
        let mut s = String::new();
        for (pid, name) in self.patch_names.iter().enumerate() {
            let _ = writeln!(s, "solid {name}");
            for (t, _) in self.triangles.iter().zip(&self.triangle_patch).filter(|(_, p)| **p as usize == pid) {
                let [a, b, c] = t.map(|i| self.vertices_m[i as usize]);
                let n = (b - a).cross(&(c - a));
                let n = if n.norm() > 0.0 { n.normalize() } else { n };
                let _ = writeln!(s, "  facet normal {:e} {:e} {:e}\n    outer loop", n.x as f32, n.y as f32, n.z as f32);
                for v in [a, b, c] {
                    let _ = writeln!(s, "      vertex {:e} {:e} {:e}", v.x as f32, v.y as f32, v.z as f32);
                }
                let _ = writeln!(s, "    endloop\n  endfacet");
            }
            let _ = writeln!(s, "endsolid {name}");
        }
        std::fs::write(path, s).map_err(|e| GeometryError::Io { file: path.display().to_string(), source: e })
    }

    /// Writes a binary STL (no patch names), coordinates in metres.
    pub fn write_binary(&self, path: &Path) -> Result<(), GeometryError> {
        let tris: Vec<stl_io::Triangle> = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices_m[i as usize]);
                let n = (b - a).cross(&(c - a));
                let n = if n.norm() > 0.0 { n.normalize() } else { n };
                let f = |v: Vec3| stl_io::Vector::new([v.x as f32, v.y as f32, v.z as f32]);
                stl_io::Triangle { normal: f(n), vertices: [f(a), f(b), f(c)] }
            })
            .collect();
        let io = |e| GeometryError::Io { file: path.display().to_string(), source: e };
        let mut file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        stl_io::write_stl(&mut file, tris.iter()).map_err(io)
    }
}

/// Nearest feature of a triangle to a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    Face,
    /// Edge between local vertices (i, i+1 mod 3).
    Edge(u8),
    Vertex(u8),
}

/// Closest point on triangle `abc` to `p` and the feature it lies on (Ericson §5.1.5).
pub fn closest_point_on_triangle(p: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> (Vec3, Feature) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (*a, Feature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (*b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, Feature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (*c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, Feature::Edge(1));
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (a + ab * v + ac * w, Feature::Face)
}

#[derive(Debug, Clone)]
struct BvhNode {
    min: Vec3,
    max: Vec3,
    /// Leaf: `count > 0`, triangles `first..first+count` of `order`; inner: children `first`, `first+1`.
    first: u32,
    count: u32,
}

/// Bounding-volume hierarchy over a subset of a mesh's triangles.
#[derive(Debug, Clone)]
struct Bvh {
    nodes: Vec<BvhNode>,
    order: Vec<u32>,
}

fn box_distance2(min: &Vec3, max: &Vec3, p: &Vec3) -> f64 {
    let mut d2 = 0.0;
    for i in 0..3 {
        let e = (min[i] - p[i]).max(p[i] - max[i]).max(0.0);
        d2 += e * e;
    }
    d2
}

impl Bvh {
    fn build(mesh: &Mesh, tris: Vec<u32>) -> Self {
        let centroids: Vec<Vec3> = mesh
            .triangles
            .iter()
            .map(|t| (mesh.vertices_m[t[0] as usize] + mesh.vertices_m[t[1] as usize] + mesh.vertices_m[t[2] as usize]) / 3.0)
            .collect();
        let mut bvh = Bvh { nodes: Vec::new(), order: tris };
        if bvh.order.is_empty() {
            return bvh;
        }
        bvh.nodes.push(BvhNode { min: Vec3::zeros(), max: Vec3::zeros(), first: 0, count: 0 });
        let n = bvh.order.len();
        bvh.split(mesh, &centroids, 0, 0, n);
        bvh
    }

    fn split(&mut self, mesh: &Mesh, centroids: &[Vec3], node: usize, lo: usize, hi: usize) {
        let (mut min, mut max) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
        let (mut cmin, mut cmax) = (min, max);
        for &t in &self.order[lo..hi] {
            for &v in &mesh.triangles[t as usize] {
                min = min.inf(&mesh.vertices_m[v as usize]);
                max = max.sup(&mesh.vertices_m[v as usize]);
            }
            cmin = cmin.inf(&centroids[t as usize]);
            cmax = cmax.sup(&centroids[t as usize]);
        }
        self.nodes[node].min = min;
        self.nodes[node].max = max;
        if hi - lo <= 4 {
            self.nodes[node].first = lo as u32;
            self.nodes[node].count = (hi - lo) as u32;
            return;
        }
        let axis = (cmax - cmin).imax();
        let mid = (lo + hi) / 2;
        self.order[lo..hi].select_nth_unstable_by(mid - lo, |&a, &b| centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis]));
        let left = self.nodes.len();
        self.nodes.push(BvhNode { min, max, first: 0, count: 0 });
        self.nodes.push(BvhNode { min, max, first: 0, count: 0 });
        self.nodes[node].first = left as u32;
        self.nodes[node].count = 0;
        self.split(mesh, centroids, left, lo, mid);
        self.split(mesh, centroids, left + 1, mid, hi);
    }

    /// Nearest triangle: (squared distance, triangle, closest point, feature).
    fn nearest(&self, mesh: &Mesh, p: &Vec3) -> Option<(f64, u32, Vec3, Feature)> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best: Option<(f64, u32, Vec3, Feature)> = None;
        let mut best_d2 = f64::INFINITY;
        // Median splits give depth <= log2(n) + 1, and each level leaves at most one sibling on
        // the stack: 128 entries cover any mesh that fits in memory.
        let mut stack = [0u32; 128];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let n = stack[top];
            let node = &self.nodes[n as usize];
            if box_distance2(&node.min, &node.max, p) >= best_d2 {
                continue;
            }
            if node.count > 0 {
                for &t in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    let [a, b, c] = mesh.triangles[t as usize].map(|i| mesh.vertices_m[i as usize]);
                    let (q, f) = closest_point_on_triangle(p, &a, &b, &c);
                    let d2 = (p - q).norm_squared();
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best = Some((d2, t, q, f));
                    }
                }
            } else {
                let (l, r) = (node.first, node.first + 1);
                let dl = box_distance2(&self.nodes[l as usize].min, &self.nodes[l as usize].max, p);
                let dr = box_distance2(&self.nodes[r as usize].min, &self.nodes[r as usize].max, p);
                let (far, near) = if dl < dr { (r, l) } else { (l, r) };
                stack[top] = far;
                stack[top + 1] = near;
                top += 2;
            }
        }
        best
    }
}

/// Signed distance to a closed, consistently oriented mesh (see the module doc).
#[derive(Debug, Clone)]
pub struct MeshSdf {
    pub mesh: Mesh,
    bvh: Bvh,
    /// Over the triangles whose patch is a wall (for the wall distance).
    wall_bvh: Bvh,
    face_normal: Vec<Vec3>,
    vertex_normal: Vec<Vec3>,
    edge_normal: HashMap<(u32, u32), Vec3>,
}

impl MeshSdf {
    /// `is_wall[patch]` selects the triangles of the wall distance.
    pub fn new(mesh: Mesh, is_wall: &[bool]) -> Self {
        let nt = mesh.triangles.len();
        let mut face_normal = Vec::with_capacity(nt);
        let mut vertex_normal = vec![Vec3::zeros(); mesh.vertices_m.len()];
        let mut edge_normal: HashMap<(u32, u32), Vec3> = HashMap::with_capacity(nt * 3 / 2);
        for t in &mesh.triangles {
            let v = t.map(|i| mesh.vertices_m[i as usize]);
            let n = (v[1] - v[0]).cross(&(v[2] - v[0]));
            let n = if n.norm() > 0.0 { n.normalize() } else { n };
            face_normal.push(n);
            for k in 0..3 {
                let e1 = v[(k + 1) % 3] - v[k];
                let e2 = v[(k + 2) % 3] - v[k];
                let angle = if e1.norm() > 0.0 && e2.norm() > 0.0 { e1.angle(&e2) } else { 0.0 };
                vertex_normal[t[k] as usize] += n * angle;
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edge_normal.entry((a.min(b), a.max(b))).or_insert_with(Vec3::zeros) += n;
            }
        }
        let all: Vec<u32> = (0..nt as u32).collect();
        let walls: Vec<u32> = all.iter().copied().filter(|&t| is_wall.get(mesh.triangle_patch[t as usize] as usize).copied().unwrap_or(true)).collect();
        let bvh = Bvh::build(&mesh, all);
        let wall_bvh = Bvh::build(&mesh, walls);
        Self { mesh, bvh, wall_bvh, face_normal, vertex_normal, edge_normal }
    }

    /// Signed distance (negative inside) and the patch of the nearest triangle.
    pub fn eval(&self, p: &Vec3) -> Sample {
        let Some((d2, t, q, feature)) = self.bvh.nearest(&self.mesh, p) else {
            return Sample { distance_m: f64::INFINITY, patch: 0 };
        };
        let tri = self.mesh.triangles[t as usize];
        let n = match feature {
            Feature::Face => self.face_normal[t as usize],
            Feature::Vertex(k) => self.vertex_normal[tri[k as usize] as usize],
            Feature::Edge(k) => {
                let (a, b) = (tri[k as usize], tri[(k as usize + 1) % 3]);
                self.edge_normal.get(&(a.min(b), a.max(b))).copied().unwrap_or(self.face_normal[t as usize])
            }
        };
        let d = d2.sqrt();
        let sign = if (p - q).dot(&n) < 0.0 { -1.0 } else { 1.0 };
        Sample { distance_m: sign * d, patch: self.mesh.triangle_patch[t as usize] }
    }

    /// Unsigned distance to the nearest wall triangle (infinite if there is none).
    pub fn wall_distance(&self, p: &Vec3) -> f64 {
        self.wall_bvh.nearest(&self.mesh, p).map(|r| r.0.sqrt()).unwrap_or(f64::INFINITY)
    }
}

/// Brute-force distance from `p` to the nearest triangle of `mesh` (for tests), metres.
pub fn brute_force_distance(mesh: &Mesh, p: &Vec3) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices_m[i as usize]);
            (p - closest_point_on_triangle(p, &a, &b, &c).0).norm_squared()
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// Generalised winding number of `mesh` at `p` (Jacobson et al. 2013; the solid angle of each
/// triangle by Van Oosterom & Strackee 1983): 1 inside a closed outward surface, 0 outside.
/// O(triangles) per point; for tests.
pub fn winding_number(mesh: &Mesh, p: &Vec3) -> f64 {
    let mut omega = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices_m[i as usize] - p);
        let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
        let num = a.dot(&b.cross(&c));
        let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
        omega += 2.0 * num.atan2(den);
    }
    omega / (4.0 * std::f64::consts::PI)
}

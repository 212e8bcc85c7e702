//! Surface extraction: a closed, consistently oriented triangle mesh of the zero level set of a
//! signed distance, by marching tetrahedra.
//!
//! Grid nodes at spacing `h` cover the domain box plus one cell on every side (where `d > 0`, so
//! the surface closes). Each cube is split into the six tetrahedra of the Freudenthal (Kuhn)
//! triangulation, all sharing the diagonal from corner (0,0,0) to (1,1,1): the split of every
//! cube face is the same seen from both cubes, so the tetrahedra form one conforming
//! triangulation and the extracted surface has no cracks. A node is inside when `d < 0`; each
//! tetrahedron with 1 or 3 inside nodes gives one triangle, with 2 a quad (two triangles), the
//! vertices on the tetrahedron's crossed edges. Vertices are shared through the key of their grid
//! edge (node pair), so the mesh is closed by construction; each triangle is oriented with its
//! normal from the inside nodes to the outside nodes, so the orientation is consistent and
//! outward. A vertex is placed on its edge by bisection of `d` (10 halvings, then linear
//! interpolation in the last bracket), kept 1e-4 h away from the nodes so that no two vertices
//! coincide. The grid is shifted by 0.137 h so that axis-aligned planes of the CSG rarely pass
//! through nodes.

use std::collections::HashMap;

use rayon::prelude::*;

use super::mesh::Mesh;
use super::sdf::{Aabb, PatchId};
use crate::Vec3;

/// Corner offsets of a cube, corner index = dx + 2 dy + 4 dz.
const CORNER: [[usize; 3]; 8] = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]];

/// The six Freudenthal tetrahedra: paths 0 -> 7 adding one axis at a time.
const TETS: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

/// Marching tetrahedra of `distance` over `bounds` at spacing `h_m`; triangles labelled by
/// `patch` at their centroids; `names` are the patch names of the mesh.
pub fn marching_tetrahedra(
    distance: &(impl Fn(&Vec3) -> f64 + Sync),
    patch: &(impl Fn(&Vec3) -> PatchId + Sync),
    bounds: &Aabb,
    h_m: f64,
    names: Vec<String>,
) -> Mesh {
    let origin = bounds.min - Vec3::repeat(1.137 * h_m);
    let ext = bounds.extent();
    let n: [usize; 3] = std::array::from_fn(|i| (ext[i] / h_m).ceil() as usize + 3);
    let node_index = |i: usize, j: usize, k: usize| (i + n[0] * (j + n[1] * k)) as u64;
    let node_pos = |id: u64| {
        let id = id as usize;
        let (i, j, k) = (id % n[0], (id / n[0]) % n[1], id / (n[0] * n[1]));
        origin + Vec3::new(i as f64, j as f64, k as f64) * h_m
    };
    // Node values, one z-slab per task.
    let slab = n[0] * n[1];
    let mut value = vec![0.0f64; slab * n[2]];
    value.par_chunks_mut(slab).enumerate().for_each(|(k, chunk)| {
        for j in 0..n[1] {
            for i in 0..n[0] {
                chunk[i + n[0] * j] = distance(&(origin + Vec3::new(i as f64, j as f64, k as f64) * h_m));
            }
        }
    });
    let inside = |id: u64| value[id as usize] < 0.0;

    let mut edge_vertex: HashMap<(u64, u64), u32> = HashMap::new();
    let mut edges: Vec<(u64, u64)> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let vid = |a: u64, b: u64, edge_vertex: &mut HashMap<(u64, u64), u32>, edges: &mut Vec<(u64, u64)>| {
        let key = (a.min(b), a.max(b));
        *edge_vertex.entry(key).or_insert_with(|| {
            edges.push(key);
            (edges.len() - 1) as u32
        })
    };
    for k in 0..n[2] - 1 {
        for j in 0..n[1] - 1 {
            for i in 0..n[0] - 1 {
                let ids: [u64; 8] = std::array::from_fn(|c| node_index(i + CORNER[c][0], j + CORNER[c][1], k + CORNER[c][2]));
                let count = ids.iter().filter(|&&id| inside(id)).count();
                if count == 0 || count == 8 {
                    continue;
                }
                for tet in TETS {
                    let v = tet.map(|c| ids[c]);
                    let (ins, outs): (Vec<u64>, Vec<u64>) = v.iter().partition(|&&id| inside(id));
                    if ins.is_empty() || outs.is_empty() {
                        continue;
                    }
                    // Direction from the inside nodes to the outside nodes.
                    let ci = ins.iter().map(|&id| node_pos(id)).sum::<Vec3>() / ins.len() as f64;
                    let co = outs.iter().map(|&id| node_pos(id)).sum::<Vec3>() / outs.len() as f64;
                    let dir = co - ci;
                    let mid = |a: u64, b: u64| 0.5 * (node_pos(a) + node_pos(b));
                    let emit = |e: [(u64, u64); 3], triangles: &mut Vec<[u32; 3]>, edge_vertex: &mut HashMap<(u64, u64), u32>, edges: &mut Vec<(u64, u64)>| {
                        let m = e.map(|(a, b)| mid(a, b));
                        let normal = (m[1] - m[0]).cross(&(m[2] - m[0]));
                        let t = e.map(|(a, b)| vid(a, b, edge_vertex, edges));
                        triangles.push(if normal.dot(&dir) >= 0.0 { t } else { [t[0], t[2], t[1]] });
                    };
                    match (ins.len(), outs.len()) {
                        (1, 3) => emit([(ins[0], outs[0]), (ins[0], outs[1]), (ins[0], outs[2])], &mut triangles, &mut edge_vertex, &mut edges),
                        (3, 1) => emit([(ins[0], outs[0]), (ins[1], outs[0]), (ins[2], outs[0])], &mut triangles, &mut edge_vertex, &mut edges),
                        _ => {
                            // Quad: cycle (a,c) (a,d) (b,d) (b,c).
                            let (a, b, c, d) = (ins[0], ins[1], outs[0], outs[1]);
                            emit([(a, c), (a, d), (b, d)], &mut triangles, &mut edge_vertex, &mut edges);
                            emit([(a, c), (b, d), (b, c)], &mut triangles, &mut edge_vertex, &mut edges);
                        }
                    }
                }
            }
        }
    }
    // Vertex positions by bisection on each crossed edge.
    let vertices_m: Vec<Vec3> = edges
        .par_iter()
        .map(|&(a, b)| {
            let (pa, pb) = (node_pos(a), node_pos(b));
            // Orient the bracket: t = 0 inside, t = 1 outside.
            let (p0, p1, mut f0, mut f1) =
                if value[a as usize] < 0.0 { (pa, pb, value[a as usize], value[b as usize]) } else { (pb, pa, value[b as usize], value[a as usize]) };
            let (mut t0, mut t1) = (0.0, 1.0);
            for _ in 0..10 {
                let tm = 0.5 * (t0 + t1);
                let fm = distance(&(p0 + (p1 - p0) * tm));
                if fm < 0.0 {
                    t0 = tm;
                    f0 = fm;
                } else {
                    t1 = tm;
                    f1 = fm;
                }
            }
            let t = if f1 - f0 > 0.0 { t0 + (t1 - t0) * (-f0 / (f1 - f0)) } else { 0.5 * (t0 + t1) };
            let t = t.clamp(1e-4, 1.0 - 1e-4);
            p0 + (p1 - p0) * t
        })
        .collect();
    let triangle_patch = triangles
        .par_iter()
        .map(|t| {
            let c = (vertices_m[t[0] as usize] + vertices_m[t[1] as usize] + vertices_m[t[2] as usize]) / 3.0;
            patch(&c)
        })
        .collect();
    Mesh { vertices_m, triangles, triangle_patch, patch_names: names }
}

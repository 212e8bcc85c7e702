//! Geometry: signed distances, the test rig, STL import/export and voxelisation.
//!
//! Laws checked: the rig's CSG signed distance agrees with a brute-force distance to its own
//! exported surface (sign exact away from the surface, distance exact outside, a bound inside);
//! the exported surface is closed, consistently oriented and encloses the analytic volume; the
//! voxel fluid volume converges to the analytic volume at second order; inlet and outlet
//! apertures sum to the channel areas; STL import keeps patches and units and rejects open or
//! mis-oriented surfaces naming the file; primitive distances are exact. Each test states its
//! tolerance and why. Figures quoted in the headers were measured on the 2-core dev machine.

use std::path::{Path, PathBuf};

use dpisim::Vec3;
use dpisim::case::Problems;
use dpisim::geometry::mesh::{MeshSdf, brute_force_distance, winding_number};
use dpisim::geometry::sdf::{Aabb, FrustumLabels, Shape};
use dpisim::geometry::voxel::{cube_fluid_fraction, square_open_fraction};
use dpisim::geometry::{self, GeometryConfig, GeometrySource, PatchKind, StlUnit, read_stl};
use proptest::prelude::*;

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpisim-geometry-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Deterministic xorshift64* in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545F4914F6CDD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn in_box(&mut self, b: &Aabb) -> Vec3 {
        Vec3::new(self.next(), self.next(), self.next()).component_mul(&b.extent()) + b.min
    }
}

fn rig() -> geometry::Device {
    geometry::build(&GeometryConfig::default(), Path::new(".")).expect("default rig builds")
}

/// Law: the rig's CSG signed distance `d` equals the distance to its own surface. The reference
/// is the exported marching-tetrahedra surface at spacing h = 0.5 mm, with a brute-force
/// nearest-triangle distance and the sign from the generalised winding number (both O(N) per
/// point, independent of the BVH and pseudo-normals). Every exported vertex lies on the zero
/// set (bisection), and every triangle lies in one grid cube crossed by it, so the two surfaces
/// are within a cube diagonal √3 h of each other (0.87 mm; the largest gaps are where marching
/// tetrahedra chamfer the rig's sharp edges, by less than h): the sign must agree where the
/// reference distance exceeds √3 h; outside the fluid, wherever the nearest rig point must lie
/// inside the domain box (union exact outside, see `sdf`), the distance must agree within h
/// (0.5 mm; measured max 0.06 mm at 400 random points: away from edges the PL surface is within
/// κh²/8 ≈ 0.01 mm); inside, `|d|` is only a lower bound (union) and must not exceed the reference
/// by more than √3 h. Also the BVH + pseudo-normal mesh SDF must
/// equal the brute-force distance to 1e-12 m with the winding-number sign. A wrong radius,
/// offset, sign convention or CSG operator shows as a disagreement of about a millimetre or a sign.
#[test]
fn rig_sdf_matches_brute_force_distance_to_exported_surface() {
    let dev = rig();
    let h = 0.5e-3;
    let dir = scratch("sdf");
    let path = dir.join("rig.stl");
    dev.write_stl(&path, h).expect("write STL");
    let mesh = read_stl(&path, StlUnit::Metre).expect("exported STL re-imports as closed and oriented");
    let tol = 3f64.sqrt() * h;
    let sdf = MeshSdf::new(mesh.clone(), &vec![true; mesh.patch_names.len()]);
    let mut rng = Rng(0x9E3779B97F4A7C15);
    let (mut sign_checked, mut dist_checked, mut max_err) = (0, 0, 0.0f64);
    for _ in 0..400 {
        let p = rng.in_box(&dev.domain);
        let d = dev.fluid(&p).distance_m;
        let reference = brute_force_distance(&mesh, &p);
        let inside_ref = winding_number(&mesh, &p) > 0.5;
        let m = sdf.eval(&p).distance_m;
        assert!((m.abs() - reference).abs() < 1e-12, "BVH distance {m} vs brute force {reference} at {p:?}");
        if reference > 1e-6 {
            assert_eq!(m < 0.0, inside_ref, "pseudo-normal sign vs winding number at {p:?}");
        }
        if reference > tol {
            assert_eq!(d < 0.0, inside_ref, "sign of the rig SDF at {:?} mm (d = {d}, reference {reference})", p * 1e3);
            sign_checked += 1;
        }
        if inside_ref {
            assert!(-d <= reference + tol, "interior bound violated at {p:?}: d = {d}, reference {reference}");
        } else if dev.domain.signed_distance(&p) < -(reference + tol) {
            let err = (d - reference).abs();
            max_err = max_err.max(err);
            assert!(err <= h, "exterior distance at {:?} mm: d = {d}, reference {reference}", p * 1e3);
            dist_checked += 1;
        }
    }
    eprintln!("sdf vs exported surface: {sign_checked} signs, {dist_checked} exterior distances, max error {:.3} mm (tol {:.3} mm)", max_err * 1e3, h * 1e3);
    assert!(sign_checked > 200 && dist_checked > 50, "too few points checked: {sign_checked}, {dist_checked}");
}

/// Law: the exported rig surface is a closed, consistently and outwardly oriented surface (the
/// importer checks every edge and the sign of the enclosed volume), and its enclosed volume
/// (divergence theorem) and its inlet/outlet patch areas converge to the analytic values. At
/// h = 0.5 and 0.25 mm the volume errors measured were about -0.05 % and -0.01 %: the surface
/// cuts the convex edges of the fluid (error ∝ h² × edge length); the tolerance 0.2 % at 0.5 mm
/// and 0.05 % at 0.25 mm allows that with margin but not a millimetre-sized mistake (a 0.1 mm
/// error in the pipe radius alone moves the volume by 0.5 %).
#[test]
fn exported_rig_surface_is_closed_and_encloses_analytic_volume() {
    let dev = rig();
    let exact = dev.analytic_fluid_volume_m3().expect("analytic volume");
    let dir = scratch("closed");
    let mut errors = Vec::new();
    for (h, tol) in [(0.5e-3, 2e-3), (0.25e-3, 5e-4)] {
        let path = dir.join("rig.stl");
        dev.write_stl(&path, h).expect("write STL");
        let mesh = read_stl(&path, StlUnit::Metre).expect("closed, consistently oriented");
        let err = mesh.signed_volume_m3() / exact - 1.0;
        errors.push(err);
        assert!(err.abs() < tol, "h = {h}: enclosed volume {} mm^3 vs analytic {} mm^3", mesh.signed_volume_m3() * 1e9, exact * 1e9);
        assert_eq!(mesh.patch_names, ["wall", "inlet_1", "inlet_2", "outlet"]);
        let areas = mesh.patch_areas_m2();
        for (name, id) in [("inlet_1", 1u16), ("inlet_2", 2), ("outlet", 3)] {
            let a = dev.analytic_patch_area_m2(id).expect("analytic area");
            // The triangles at a patch's rim get the label of whichever surface is nearer their
            // centroid: the patch area is right to about one cell row along its perimeter.
            let perimeter = if id == 3 { 4.0 * 24e-3 } else { 2.0 * (1.5e-3 + 4e-3) };
            assert!((areas[id as usize] - a).abs() < perimeter * h, "{name}: area {} mm^2 vs {} mm^2 at h = {h}", areas[id as usize] * 1e6, a * 1e6);
        }
    }
    eprintln!("exported volume relative errors at h = 0.5, 0.25 mm: {errors:?}");
}

/// Law: the voxel fluid volume Σ f h³ converges to the exact volume at second order (tangent
/// plane in each cut cell, Scardovelli–Zaleski volume: O(h²) on smooth walls, see `voxel`).
/// Three cell sizes 0.8, 0.4, 0.2 mm (the 1.5 mm inlet and the 7 mm pipe do not align with
/// them). Measured relative errors 1.86e-3, 3.45e-4, 2.96e-5 (all positive), pairwise orders 2.4
/// and 3.5; a fourth grid outside this test (h = 0.1 mm: 9.45e-6, 85 s, 4 GB) gives 1.65 for the
/// last pair and 2.5 on average over 0.8 -> 0.1 mm: the pairwise order fluctuates (convex and
/// concave walls err in opposite directions and partly cancel), so the test asserts the order
/// over the whole range, >= 1.8, each pair >= 1.2, and the finest error below 0.01 %. A
/// first-order method (a staircase, a plane offset wrong by O(h)) gives ~1 and fails.
#[test]
fn voxel_fluid_volume_converges_to_analytic_at_second_order() {
    let dev = rig();
    let mut errs = Vec::new();
    for h in [0.8e-3, 0.4e-3, 0.2e-3] {
        let v = dev.voxelise(h).expect("voxelise");
        let exact = v.analytic_fluid_volume_m3.expect("analytic volume of the rounded grid box");
        errs.push((v.fluid_volume_m3() - exact).abs() / exact);
    }
    let order_coarse = (errs[0] / errs[1]).log2();
    let order_fine = (errs[1] / errs[2]).log2();
    eprintln!("voxel volume relative errors {errs:?}, observed orders {order_coarse:.2}, {order_fine:.2}, overall {:.2}", 0.5 * (errs[0] / errs[2]).log2());
    let order_overall = 0.5 * (errs[0] / errs[2]).log2();
    assert!(order_overall >= 1.8, "observed order {order_overall} over 0.8 -> 0.2 mm (errors {errs:?})");
    assert!(order_coarse >= 1.2 && order_fine >= 1.2, "observed orders {order_coarse}, {order_fine} (errors {errs:?})");
    assert!(errs[2] < 1e-4, "finest relative error {}", errs[2]);
}

/// Law: the apertures of the open domain-boundary faces of each inlet sum to the channel's
/// cross-section w × h_i (from the default `TestRigConfig`), and those of the outlet to the
/// plenum's W × D. With h = 0.25 mm, where the rig's dimensions are multiples of h (checked
/// here from the config), every edge of these rectangles lies on cell faces: exact to rounding
/// (1e-9 relative). Otherwise (and at h = 0.3 mm) the edges cut faces; the line-cut aperture is
/// exact for a straight edge, so only faces holding a rectangle corner can err, each by at most
/// its area: tolerance 4 h². A wrong patch tag, a missing boundary face or a wrong line-cut
/// formula fails.
/// Also the interior y-faces across the tapered pipe at y ≈ 30 mm sum to the disc π r(y)²: each
/// face cut by the circle is approximated by its tangent line, an O(κ h³) error per face, O(h²)
/// in all (an overestimate, the disc being convex); measured +3.4e-4 at h = 0.25 mm and +5.3e-4
/// at 0.3 mm (ratio 1.55 against (0.3/0.25)² = 1.44); tolerance 0.1 %.
#[test]
fn inlet_and_outlet_apertures_sum_to_their_areas() {
    let dev = rig();
    let c = dpisim::geometry::TestRigConfig::default();
    // Edges of the patch rectangles relative to the box origin (mm): on 0.25 mm faces?
    let edges_mm = [c.inlet_height_mm, c.inlet_width_mm, c.chamber_diameter_mm / 2.0, c.cup_depth_mm + c.margin_mm,
        c.plenum_width_mm / 2.0, c.plenum_depth_mm / 2.0, c.margin_mm];
    let on_quarter_mm = edges_mm.iter().all(|e| ((e / 0.25) - (e / 0.25).round()).abs() < 1e-9);
    let fine = if on_quarter_mm { (0.25e-3, 1e-9, 0.0) } else { (0.25e-3, 0.0, 4.0 * 0.25e-3 * 0.25e-3) };
    for (h, tol_rel, tol_abs) in [fine, (0.3e-3, 0.0, 4.0 * 0.3e-3 * 0.3e-3)] {
        let v = dev.voxelise(h).expect("voxelise");
        let report = v.report();
        eprintln!("{report}");
        let json = serde_json::to_value(&report).expect("report serialises");
        assert!(json["fluid_volume_mm3"].as_f64().is_some() && json["patches"][1]["name"] == "inlet_1");
        for name in ["inlet_1", "inlet_2", "outlet"] {
            let id = dev.patch_id(name).expect("patch");
            let area = v.boundary_area_m2(id);
            let exact = dev.analytic_patch_area_m2(id).expect("analytic");
            let tol = tol_rel * exact + tol_abs;
            eprintln!("h = {} mm: {name} aperture sum {:.6} mm^2, exact {:.6} mm^2", h * 1e3, area * 1e6, exact * 1e6);
            assert!((area - exact).abs() <= tol, "h = {h}: {name} apertures sum to {} mm^2, expected {} mm^2", area * 1e6, exact * 1e6);
        }
        let wall = report.patches.iter().find(|p| p.name == "wall").expect("wall");
        assert_eq!(wall.open_boundary_faces, 0, "no wall face of the domain box may be open");
        // The y-faces nearest y = 30 mm cut the tapered pipe: their apertures sum to the disc.
        let [nx, ny, nz] = v.dims;
        let j = ((30e-3 - v.origin_m.y) / h).round() as usize;
        let y = v.origin_m.y + j as f64 * h;
        let sum: f64 = (0..nz).flat_map(|k| (0..nx).map(move |i| (i, k))).map(|(i, k)| v.aperture_y[i + nx * (j + (ny + 1) * k)]).sum::<f64>() * h * h;
        let (r1, r2) = (0.5e-3 * c.pipe_diameter_mm, 0.5e-3 * c.pipe_outlet_diameter_mm);
        let (y0, y1) = (1e-3 * c.chamber_height_mm, 1e-3 * c.pipe_outlet_y_mm);
        let radius = r1 + (r2 - r1) * (y - y0) / (y1 - y0);
        let disc = std::f64::consts::PI * radius * radius;
        eprintln!("h = {} mm: pipe section at y = {:.3} mm: aperture sum {:.5} mm^2, disc {:.5} mm^2", h * 1e3, y * 1e3, sum * 1e6, disc * 1e6);
        assert!((sum - disc).abs() <= PIPE_SECTION_TOL * disc, "pipe section {} mm^2 vs {} mm^2", sum * 1e6, disc * 1e6);
    }
}

/// Relative tolerance of the pipe's cross-section from face apertures (see the test header).
const PIPE_SECTION_TOL: f64 = 1e-3;

/// A cube [0,10]^3 (file units) as ASCII STL: the -z face (2 triangles) is solid "inlet", the +z
/// face "outlet", the rest "wall"; outward normals. `skip` drops one triangle, `flip` reverses one.
fn cube_ascii(skip: Option<usize>, flip: Option<usize>) -> String {
    let v = |i: usize| [(i & 1) as f64 * 10.0, ((i >> 1) & 1) as f64 * 10.0, ((i >> 2) & 1) as f64 * 10.0];
    // Outward-oriented triangles of the unit cube (corner index = x + 2y + 4z).
    let tris: [[usize; 3]; 12] = [
        [0, 2, 3], [0, 3, 1], // -z
        [4, 5, 7], [4, 7, 6], // +z
        [0, 1, 5], [0, 5, 4], // -y
        [2, 6, 7], [2, 7, 3], // +y
        [0, 4, 6], [0, 6, 2], // -x
        [1, 3, 7], [1, 7, 5], // +x
    ];
    let mut s = String::new();
    for (name, range) in [("inlet", 0..2), ("outlet", 2..4), ("wall", 4..12)] {
        s += &format!("solid {name}\n");
        for t in range {
            if Some(t) == skip {
                continue;
            }
            let mut tri = tris[t];
            if Some(t) == flip {
                tri.swap(1, 2);
            }
            s += "  facet normal 0 0 0\n    outer loop\n";
            for i in tri {
                let p = v(i);
                s += &format!("      vertex {} {} {}\n", p[0], p[1], p[2]);
            }
            s += "    endloop\n  endfacet\n";
        }
        s += &format!("endsolid {name}\n");
    }
    s
}

/// Law: STL import keeps the patch names of a multi-solid ASCII file, merges shared vertices
/// (8 for a cube), applies the unit (volume 1000 mm³ = 1e-6 m³ in mm, 1e-15 m³ in um, 1000 m³ in
/// m; exact in floating point to 1e-12 relative) and round-trips through our ASCII multi-solid
/// and binary writers; an open surface (one triangle removed) and a flipped triangle are
/// rejected with messages naming the file, the problem, the count and an example edge in mm.
#[test]
fn stl_import_keeps_patches_units_and_rejects_open_or_flipped_surfaces() {
    let dir = scratch("stl");
    let path = dir.join("cube.stl");
    std::fs::write(&path, cube_ascii(None, None)).unwrap();
    for (unit, volume) in [(StlUnit::Millimetre, 1e-6), (StlUnit::Micrometre, 1e-15), (StlUnit::Metre, 1e3)] {
        let m = read_stl(&path, unit).expect("closed cube");
        assert_eq!(m.patch_names, ["inlet", "outlet", "wall"]);
        assert_eq!(m.vertices_m.len(), 8);
        assert_eq!(m.triangle_patch.iter().filter(|&&p| p == 0).count(), 2);
        assert!((m.signed_volume_m3() / volume - 1.0).abs() < 1e-12, "{unit:?}: volume {}", m.signed_volume_m3());
    }
    let m = read_stl(&path, StlUnit::Millimetre).unwrap();
    let ascii = dir.join("round.stl");
    m.write_ascii_multi_solid(&ascii).unwrap();
    let back = read_stl(&ascii, StlUnit::Metre).expect("ASCII round trip");
    assert_eq!(back.patch_names, m.patch_names);
    assert_eq!(back.triangle_patch, m.triangle_patch);
    assert!((back.signed_volume_m3() / 1e-6 - 1.0).abs() < 1e-6);
    let binary = dir.join("binary.stl");
    m.write_binary(&binary).unwrap();
    let bin = read_stl(&binary, StlUnit::Metre).expect("binary round trip");
    assert_eq!(bin.patch_names, ["binary"], "a binary STL is one patch named after the file stem");
    assert_eq!((bin.vertices_m.len(), bin.triangles.len()), (8, 12));
    assert!((bin.signed_volume_m3() / 1e-6 - 1.0).abs() < 1e-6);

    let open = dir.join("open.stl");
    std::fs::write(&open, cube_ascii(Some(5), None)).unwrap();
    let e = read_stl(&open, StlUnit::Millimetre).expect_err("open surface").to_string();
    assert!(e.contains("open.stl") && e.contains("not closed") && e.contains("3 open edges") && e.contains("mm"), "{e}");
    let flipped = dir.join("flipped.stl");
    std::fs::write(&flipped, cube_ascii(None, Some(7))).unwrap();
    let e = read_stl(&flipped, StlUnit::Millimetre).expect_err("flipped triangle").to_string();
    assert!(e.contains("flipped.stl") && e.contains("inconsistent orientation") && e.contains("3 edges"), "{e}");
    let garbage = dir.join("garbage.stl");
    std::fs::write(&garbage, "hello").unwrap();
    let e = read_stl(&garbage, StlUnit::Millimetre).expect_err("not an STL").to_string();
    assert!(e.contains("garbage.stl"), "{e}");
}

/// Law: an STL device built from a case section has the patches and kinds named in the case;
/// its signed distance is exact for the cube (-5 mm at the centre); its wall distance ignores the
/// inlet and outlet faces (1 mm above the inlet face the nearest wall is a side face 5 mm away,
/// exact to 1e-12 m). Its voxel volume is the cube's 1000 mm³: when the faces lie on cell faces
/// (h = 0.5 mm, the domain starts 2 mm below the cube) every cell is exact except the 8 corner
/// cells, whose centres are equidistant from three faces, so the central-difference gradient is
/// the diagonal and the cell loses a corner tetrahedron, h³/6 (measured: one such cell,
/// -0.021 mm³): tolerance 8 h³/6, and at most 8 cut cells; with h = 0.7 mm
/// only the cells cut by the cube's edges are not exact (outside an edge the distance is
/// rounded, so the tangent plane is oblique): measured +0.12 %, tolerance 0.5 %. A patch named in
/// the case but absent from the file is an error naming the key and the patches found.
#[test]
fn stl_device_voxel_volume_and_patches_match_the_mesh() {
    let dir = scratch("stldev");
    std::fs::write(dir.join("cube.stl"), cube_ascii(None, None)).unwrap();
    let mut cfg = GeometryConfig { source: GeometrySource::Stl, cell_size_mm: 1.0, ..Default::default() };
    cfg.stl.path = Some("cube.stl".into());
    cfg.stl.inlets = vec!["inlet".into()];
    cfg.stl.outlets = vec!["exit".into()];
    let e = geometry::build(&cfg, &dir).expect_err("unknown outlet patch").to_string();
    assert!(e.contains("geometry.stl.outlets") && e.contains("exit") && e.contains("inlet, outlet, wall"), "{e}");
    cfg.stl.outlets = vec!["outlet".into()];
    let dev = geometry::build(&cfg, &dir).expect("STL device");
    let kinds: Vec<(String, PatchKind)> = dev.patches.iter().map(|p| (p.name.clone(), p.kind)).collect();
    assert_eq!(kinds, [("inlet".to_string(), PatchKind::Inlet), ("outlet".into(), PatchKind::Outlet), ("wall".into(), PatchKind::Wall)]);
    let centre = Vec3::new(5e-3, 5e-3, 5e-3);
    assert!((dev.fluid(&centre).distance_m + 5e-3).abs() < 1e-12);
    let near_inlet = Vec3::new(5e-3, 5e-3, 1e-3);
    assert_eq!(dev.patches[dev.fluid(&near_inlet).patch as usize].name, "inlet");
    assert!((dev.body.wall_distance(&near_inlet) - 5e-3).abs() < 1e-12, "wall distance {}", dev.body.wall_distance(&near_inlet));
    let v = dev.voxelise(0.5e-3).expect("voxelise");
    let corner_cells = 8.0 * (0.5e-3f64).powi(3) / 6.0;
    assert!((v.fluid_volume_m3() - 1e-6).abs() <= corner_cells, "aligned voxel volume {} mm^3", v.fluid_volume_m3() * 1e9);
    // Faces on cell faces cut no cell: only the (at most 8) corner cells are cut.
    assert!(v.report().cells_cut <= 8, "{} cut cells in an aligned cube", v.report().cells_cut);
    let v = dev.voxelise(0.7e-3).expect("voxelise");
    assert!((v.fluid_volume_m3() / 1e-6 - 1.0).abs() < 5e-3, "voxel volume {} mm^3", v.fluid_volume_m3() * 1e9);
    let report = v.report();
    assert!((report.analytic_fluid_volume_mm3.expect("mesh volume") - 1000.0).abs() < 1e-9);
    assert_eq!(report.patches[0].analytic_area_mm2.map(|a| (a * 1e6).round() / 1e6), Some(100.0), "inlet face area");
    assert!(report.patches[0].cut_cells > 0 && report.patches[0].open_boundary_faces == 0, "the STL inlet is embedded");
}

/// Law: the plane-cut cube volume (Scardovelli–Zaleski) and the line-cut square area equal the
/// fraction of a 200³ (2000²) sub-sample grid of the cell on the fluid side of the same plane
/// (line), for random normals and offsets. Sub-sampling errs by O(1/200) of the cut area:
/// tolerance 1.5e-2 (2e-3 in 2-D). A wrong case boundary in the piecewise formula errs by far more.
/// A plane parallel to an axis gives exactly the 2-D section's area (1-D: ½ - d/h), to 1e-15.
#[test]
fn plane_cut_cell_fractions_match_sub_sampling() {
    // Planes parallel to two or one axes: exact (to rounding) in the reduced 2-D / 1-D forms.
    for d in [-0.45, -0.2, 0.0, 0.3] {
        assert!((cube_fluid_fraction(&Vec3::new(0.0, -1.0, 0.0), d, 1.0) - (0.5 - d)).abs() < 1e-15);
        let diag = Vec3::new(1.0, 1.0, 0.0).normalize();
        let sampled_free = square_open_fraction([diag.x, diag.y], d, 1.0);
        assert!((cube_fluid_fraction(&diag, d, 1.0) - sampled_free).abs() < 1e-15, "prism = its section");
    }
    let mut rng = Rng(12345);
    let n = 200;
    for _ in 0..8 {
        let g = Vec3::new(rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5).normalize();
        let d = (rng.next() - 0.5) * 1.4;
        let exact = cube_fluid_fraction(&g, d, 1.0);
        let mut inside = 0usize;
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let x = Vec3::new((i as f64 + 0.5) / n as f64 - 0.5, (j as f64 + 0.5) / n as f64 - 0.5, (k as f64 + 0.5) / n as f64 - 0.5);
                    inside += usize::from(d + g.dot(&x) < 0.0);
                }
            }
        }
        let sampled = inside as f64 / (n * n * n) as f64;
        assert!((exact - sampled).abs() < 1.5e-2, "cube: g {g:?} d {d}: {exact} vs sampled {sampled}");
        let t = [g.x, g.y];
        let exact2 = square_open_fraction(t, d, 1.0);
        let m = 2000;
        let mut open = 0usize;
        for i in 0..m {
            for j in 0..m {
                let (x, y) = ((i as f64 + 0.5) / m as f64 - 0.5, (j as f64 + 0.5) / m as f64 - 0.5);
                open += usize::from(d + t[0] * x + t[1] * y < 0.0);
            }
        }
        let sampled2 = open as f64 / (m * m) as f64;
        assert!((exact2 - sampled2).abs() < 2e-3, "square: t {t:?} d {d}: {exact2} vs {sampled2}");
    }
}

/// Law: the `[geometry]` section's defaults validate cleanly; a too-narrow inlet (below 2
/// cells), a cup wider than the chamber, an inlet taller than the chamber, a NaN outlet position
/// and a missing STL file
/// are each reported under their own key; an unknown key is rejected by the parser; the
/// serialised section parses back to itself.
#[test]
fn geometry_config_validation_names_the_key() {
    let mut p = Problems::default();
    GeometryConfig::default().validate("geometry", Path::new("."), &mut p);
    assert!(p.is_empty(), "{p}");
    let mut cfg = GeometryConfig::default();
    cfg.rig.inlet_width_mm = 0.4;
    cfg.rig.cup_diameter_mm = 15.0;
    cfg.rig.inlet_height_mm = 9.0;
    cfg.rig.pipe_outlet_y_mm = f64::NAN;
    let mut p = Problems::default();
    cfg.validate("geometry", Path::new("."), &mut p);
    let keys: Vec<&str> = p.0.iter().map(|q| q.key.as_str()).collect();
    for k in ["geometry.rig.inlet_width_mm", "geometry.rig.cup_diameter_mm", "geometry.rig.inlet_height_mm", "geometry.rig.pipe_outlet_y_mm"] {
        assert!(keys.contains(&k), "{k} missing in {p}");
    }
    let mut cfg = GeometryConfig { source: GeometrySource::Stl, ..Default::default() };
    cfg.stl.path = Some("no_such.stl".into());
    let mut p = Problems::default();
    cfg.validate("geometry", Path::new("/nonexistent"), &mut p);
    assert_eq!(p.0.len(), 1, "{p}");
    assert_eq!(p.0[0].key, "geometry.stl.path");
    assert!(geometry::build(&cfg, Path::new("/nonexistent")).is_err());
    let parsed: Result<GeometryConfig, _> = toml::from_str("cell_size_mm = 0.2\n[rig]\nchamber_diameter = 12\n");
    assert!(parsed.unwrap_err().to_string().contains("chamber_diameter"));
    let parsed: GeometryConfig = toml::from_str("source = \"stl\"\n[stl]\nunit = \"um\"\npath = \"a.stl\"\n").expect("stl section");
    assert_eq!((parsed.source, parsed.stl.unit), (GeometrySource::Stl, StlUnit::Micrometre));
    // The resolved section (what `dpisim check` prints) parses back to itself.
    let text = toml::to_string(&GeometryConfig::default()).expect("serialise");
    assert_eq!(toml::from_str::<GeometryConfig>(&text).expect("parse back"), GeometryConfig::default(), "{text}");
    assert_eq!(toml::from_str::<GeometryConfig>(&toml::to_string(&parsed).unwrap()).unwrap(), parsed);
}

/// Law: the voxel sections PNG shows the fluid and the patches: it decodes to 1600 x 1000 and
/// contains the inlet green and the outlet red (cells behind the open inlet and outlet faces).
#[test]
fn sections_png_shows_inlets_and_outlet() {
    let v = rig().voxelise(0.5e-3).expect("voxelise");
    let dir = scratch("png");
    let path = dir.join("sections.png");
    v.write_sections_png(&path).expect("png");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (1600, 1000));
    let px = info.buffer_size() / (info.width * info.height) as usize;
    // Only the three section panels count, not the legend (right column, lower half).
    let w = info.width as usize;
    let has = |c: [u8; 3]| buf[..info.buffer_size()].chunks(px).enumerate().any(|(n, p)| (n % w < 1100 || n / w < 500) && p[..3] == c);
    assert!(has([30, 170, 60]), "no inlet green in the PNG");
    assert!(has([210, 40, 40]), "no outlet red in the PNG");
    if let Ok(keep) = std::env::var("DPISIM_KEEP_PNG") {
        std::fs::copy(&path, keep).unwrap();
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Law: the box SDF equals the clamp-based brute force (outside: |p - clamp(p)|; inside:
    /// minus the distance to the nearest face), exact to 1e-12 m (same arithmetic, no
    /// approximation anywhere); inside, the label is that of the nearest face.
    #[test]
    fn box_sdf_equals_clamped_closest_point_distance(
        c in prop::array::uniform3(-1e-2..1e-2f64), h in prop::array::uniform3(1e-4..1e-2f64),
        u in prop::array::uniform3(-1.5..1.5f64))
    {
        // Points around the box, about 30 % of them inside.
        let (c, h) = (Vec3::from(c), Vec3::from(h));
        let p = c + Vec3::from(u).component_mul(&h);
        let b = Aabb::new(c - h, c + h);
        let shape = Shape::Box { bounds: b, labels: [0, 1, 2, 3, 4, 5] };
        let s = shape.eval(&p);
        let clamped = p.zip_map(&b.min, f64::max).zip_map(&b.max, f64::min);
        let expected = if b.contains(&p) {
            -(0..3).map(|i| (p[i] - b.min[i]).min(b.max[i] - p[i])).fold(f64::INFINITY, f64::min)
        } else {
            (p - clamped).norm()
        };
        prop_assert!((s.distance_m - expected).abs() < 1e-12, "{} vs {}", s.distance_m, expected);
        if b.contains(&p) {
            // The label is the nearest face's (-x, +x, -y, +y, -z, +z = 0..6).
            let gaps = [p.x - b.min.x, b.max.x - p.x, p.y - b.min.y, b.max.y - p.y, p.z - b.min.z, b.max.z - p.z];
            let nearest = (0..6).min_by(|&i, &j| gaps[i].total_cmp(&gaps[j])).unwrap();
            prop_assert_eq!(s.patch as usize, nearest);
        }
    }

    /// Law: a capped cylinder along an arbitrary axis (our frustum with equal radii) equals the
    /// textbook cylinder distance in axis coordinates (ρ, η): outside
    /// `√(max(ρ-r,0)² + max(|η-L/2|-L/2,0)²)`, inside `-min(r-ρ, η, L-η)`; and a Transform of a
    /// y-axis cylinder to the same axis gives the same value. Exact to 1e-12 m. The side/cap
    /// label is the nearest part.
    #[test]
    fn cylinder_sdf_equals_axis_coordinate_distance(
        a in prop::array::uniform3(-1e-2..1e-2f64), axis in prop::array::uniform3(-1.0..1.0f64),
        len in 1e-3..2e-2f64, r in 1e-4..1e-2f64, q in prop::array::uniform3(-1.0..1.0f64))
    {
        let axis = Vec3::from(axis);
        prop_assume!(axis.norm() > 0.1);
        let u = axis.normalize();
        let a = Vec3::from(a);
        // Points in a cube around the cylinder's middle, of half-size 0.8 max(L/2, r): a good
        // share inside, near the side and near the caps.
        let p = a + u * (0.5 * len) + Vec3::from(q) * (0.8 * (0.5 * len).max(r));
        let b = a + u * len;
        let labels = FrustumLabels { side: 0, cap_a: 1, cap_b: 2 };
        let cyl = Shape::cylinder(a, b, r, labels);
        let eta = (p - a).dot(&u);
        let rho = ((p - a) - u * eta).norm();
        let (dx, dy) = (rho - r, (eta - 0.5 * len).abs() - 0.5 * len);
        let expected = if dx > 0.0 || dy > 0.0 { (dx.max(0.0).powi(2) + dy.max(0.0).powi(2)).sqrt() } else { -(r - rho).min(eta).min(len - eta) };
        let s = cyl.eval(&p);
        prop_assert!((s.distance_m - expected).abs() < 1e-12, "{} vs {}", s.distance_m, expected);
        let rotation = nalgebra::UnitQuaternion::rotation_between(&Vec3::y(), &u).unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let moved = Shape::Transform { rotation, translation: a, shape: Box::new(Shape::cylinder(Vec3::zeros(), Vec3::new(0.0, len, 0.0), r, labels)) };
        prop_assert!((moved.eval(&p).distance_m - expected).abs() < 1e-12);
        if dx < 0.0 && dy < 0.0 {
            let nearest_side = (r - rho) < eta.min(len - eta);
            prop_assert_eq!(s.patch == 0, nearest_side);
        }
    }
}

/// Law: in the tapered pipe, far from the chamber and the plenum, the stored wall distance at a
/// cell centre is the exact distance to the cone, (r(y) - ρ) / √(1 + s²) with taper s = dr/dy
/// (1e-12 m: one primitive gives it, no CSG bound involved), and within 2 cells of the wall the
/// wall normal is the cone's outward normal (ρ̂ - s ŷ) / √(1 + s²) to 1e-5 (central differences of
/// a linear field are exact; f32 storage). A wrong sign convention or a normal pointing into the
/// fluid fails. And the embedded wall area of the cells between two y-face planes (20 and 40 mm,
/// rounded to faces), from the aperture balance `Voxels::embedded_area_vector_m2`, equals the
/// frustum's lateral area: one smooth surface per cell, tangent-line apertures, O(h²);
/// measured -0.028 % at h = 0.4 mm (455.00 vs 455.13 mm² on the default rig); tolerance 0.2 %.
#[test]
fn wall_distance_and_normal_in_the_pipe_are_those_of_the_cone() {
    let v = rig().voxelise(0.4e-3).expect("voxelise");
    let h = v.cell_size_m;
    // The default rig's pipe: radius r0 at the chamber top y0, a straight taper of slope s.
    let c = dpisim::geometry::TestRigConfig::default();
    let (r0, y0) = (0.5e-3 * c.pipe_diameter_mm, 1e-3 * c.chamber_height_mm);
    let s = 0.5e-3 * (c.pipe_outlet_diameter_mm - c.pipe_diameter_mm) / (1e-3 * c.pipe_outlet_y_mm - y0);
    let radius = |y: f64| r0 + s * (y - y0);
    let (mut checked, mut normals) = (0, 0);
    for k in 0..v.dims[2] {
        for j in 0..v.dims[1] {
            for i in 0..v.dims[0] {
                let p = v.origin_m + Vec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h;
                let rho = (p.x * p.x + p.z * p.z).sqrt();
                let r = radius(p.y);
                if !(20e-3..40e-3).contains(&p.y) || rho >= r || rho < 1e-4 {
                    continue;
                }
                let c = v.cell_index(i, j, k);
                let expected = (r - rho) / (1.0 + s * s).sqrt();
                assert!((v.wall_distance_m[c] - expected).abs() < 1e-12, "wall distance {} vs {expected} at {p:?}", v.wall_distance_m[c]);
                checked += 1;
                if expected < 2.0 * h {
                    let n = Vec3::new(p.x / rho, -s, p.z / rho) / (1.0 + s * s).sqrt();
                    let got = Vec3::new(v.wall_normal[c][0] as f64, v.wall_normal[c][1] as f64, v.wall_normal[c][2] as f64);
                    assert!((got - n).norm() < 1e-5, "wall normal {got:?} vs {n:?} at {p:?}");
                    normals += 1;
                }
            }
        }
    }
    assert!(checked > 1000 && normals > 100, "{checked} cells, {normals} normals");
    // The embedded area (aperture balance) of the cells between two y-face planes in the pipe is
    // the frustum's lateral area π (r_a + r_b) √(Δy² + Δr²).
    let oy = v.origin_m.y;
    let (j0, j1) = (((20e-3 - oy) / h).ceil() as usize, ((40e-3 - oy) / h).floor() as usize);
    let (ya, yb) = (oy + j0 as f64 * h, oy + j1 as f64 * h);
    let mut area = 0.0;
    for k in 0..v.dims[2] {
        for j in j0..j1 {
            for i in 0..v.dims[0] {
                area += v.embedded_area_vector_m2(i, j, k).norm();
            }
        }
    }
    let (ra, rb) = (radius(ya), radius(yb));
    let lateral = std::f64::consts::PI * (ra + rb) * ((yb - ya).powi(2) + (rb - ra).powi(2)).sqrt();
    eprintln!("pipe wall area between y = {:.1} and {:.1} mm from apertures: {:.4} mm^2, exact {:.4} mm^2", ya * 1e3, yb * 1e3, area * 1e6, lateral * 1e6);
    assert!((area / lateral - 1.0).abs() < 2e-3, "embedded area {} mm^2 vs {} mm^2", area * 1e6, lateral * 1e6);
}

/// Law: an STL device given as one file per patch (`files = [{ path, patch }]`) gets the patch
/// names of the case, shares the vertices across files (the union is closed: 8 vertices) and
/// encloses the cube's volume; a single file of the set alone is an open surface and rejected;
/// rims that differ by 0.2 um are open unless `merge_tolerance_um` (here 1 um) welds them.
#[test]
fn stl_device_from_one_file_per_patch_is_closed() {
    let dir = scratch("files");
    let text = cube_ascii(None, None);
    // Split the multi-solid text into its three solids, one file each, renamed.
    let mut files = Vec::new();
    for (block, name) in text.split_inclusive("endsolid").zip(["in_face", "out_face", "walls"]) {
        let block = block.trim_start().to_string() + " x\n";
        let file = format!("{name}.stl");
        std::fs::write(dir.join(&file), block).unwrap();
        files.push(geometry::StlPatchFile { path: file.into(), patch: name.into() });
    }
    let mut cfg = GeometryConfig { source: GeometrySource::Stl, cell_size_mm: 1.0, ..Default::default() };
    cfg.stl.files = files;
    cfg.stl.inlets = vec!["in_face".into()];
    cfg.stl.outlets = vec!["out_face".into()];
    let dev = geometry::build(&cfg, &dir).expect("three files close the cube");
    let names: Vec<&str> = dev.patches.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["in_face", "out_face", "walls"]);
    let geometry::Body::Mesh(m) = &dev.body else { panic!("an STL device has a mesh body") };
    assert_eq!(m.mesh.vertices_m.len(), 8);
    assert!((m.mesh.signed_volume_m3() / 1e-6 - 1.0).abs() < 1e-12);
    let e = read_stl(&dir.join("walls.stl"), StlUnit::Millimetre).expect_err("one patch alone is open").to_string();
    assert!(e.contains("walls.stl") && e.contains("open edges"), "{e}");
    // The inlet file written with its corner (0,0,0) rounded differently (0.0002 mm off): the
    // rims no longer match bitwise, so the set is open, until vertices within 1 um are welded.
    let shifted = std::fs::read_to_string(dir.join("in_face.stl")).unwrap().replace("vertex 0 0 0", "vertex 0.0002 0 0");
    std::fs::write(dir.join("in_face.stl"), shifted).unwrap();
    let e = geometry::build(&cfg, &dir).expect_err("rims differ by 0.2 um").to_string();
    assert!(e.contains("in_face.stl") && e.contains("open edges"), "{e}");
    cfg.stl.merge_tolerance_um = 1.0;
    let dev = geometry::build(&cfg, &dir).expect("welded within 1 um");
    let geometry::Body::Mesh(m) = &dev.body else { panic!("an STL device has a mesh body") };
    // The weld keeps the first-read copy (0.2 um off): the volume moves by < 0.2 um x 100 mm².
    assert_eq!(m.mesh.triangles.len(), 12);
    assert!((m.mesh.signed_volume_m3() / 1e-6 - 1.0).abs() < 2e-5, "{}", m.mesh.signed_volume_m3());
}

/// Law: voxelisation and surface export are deterministic and do not depend on the number of
/// threads: one thread and the default pool give bit-identical fractions, apertures, wall
/// distances, patch tags and meshes (each cell is computed alone; the mesh is assembled serially).
#[test]
fn voxels_and_export_do_not_depend_on_thread_count() {
    let dev = rig();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let (v1, m1) = one.install(|| (dev.voxelise(0.8e-3).unwrap(), dev.surface_mesh(0.8e-3).unwrap()));
    let (v, m) = (dev.voxelise(0.8e-3).unwrap(), dev.surface_mesh(0.8e-3).unwrap());
    assert_eq!(v1.fluid_fraction, v.fluid_fraction);
    assert_eq!((&v1.aperture_x, &v1.aperture_y, &v1.aperture_z), (&v.aperture_x, &v.aperture_y, &v.aperture_z));
    assert_eq!(v1.wall_distance_m, v.wall_distance_m);
    assert_eq!((&v1.cell_patch, &v1.face_patch_x), (&v.cell_patch, &v.face_patch_x));
    assert_eq!((&m1.vertices_m, &m1.triangles, &m1.triangle_patch), (&m.vertices_m, &m.triangles, &m.triangle_patch));
}

/// Law: the analytic rig volume (module `rig`: parts added, the chamber/channel overlap
/// subtracted exactly) holds for any valid set of dimensions, not only the defaults (whose planes
/// all lie on 0.25 mm cell faces). For four random valid rigs (chamber 10–16 mm, inlets 1–2 mm
/// wide and 1 mm up to the chamber height, pipes tapering both ways) the voxel volume converges
/// to it: errors at h = 0.5, 0.25 mm measured +1.1e-3..+1.9e-3 and +2.1e-4..+6.1e-4, orders
/// 1.65–2.5 (a further halving, 0.125 mm, measured once outside the test: 6.6e-5..8.4e-5, orders
/// 1.5–2.9). Asserted: error at 0.25 mm < 0.1 % and order >= 1.3. A missed or double-counted
/// overlap (e.g. the inlet segment inside the chamber, 0.3–1 % of the volume) would stall the
/// error at that level and fail both.
#[test]
fn analytic_rig_volume_holds_for_random_valid_dimensions() {
    let mut rng = Rng(0xD1B54A32D192ED03);
    let mut tested = 0;
    while tested < 4 {
        let mut cfg = GeometryConfig::default();
        let r = &mut cfg.rig;
        r.chamber_diameter_mm = 10.0 + 6.0 * rng.next();
        r.chamber_height_mm = 4.0 + 4.0 * rng.next();
        r.cup_diameter_mm = 2.0 + 3.0 * rng.next();
        r.cup_depth_mm = 1.0 + 2.0 * rng.next();
        r.inlet_width_mm = 1.0 + rng.next();
        r.inlet_height_mm = 1.0 + (r.chamber_height_mm - 1.0) * rng.next();
        r.pipe_diameter_mm = 5.0 + 3.0 * rng.next();
        r.pipe_outlet_diameter_mm = r.pipe_diameter_mm * (0.8 + 0.4 * rng.next());
        r.pipe_outlet_y_mm = 20.0 + 20.0 * rng.next();
        r.plenum_length_mm = 5.0 + 5.0 * rng.next();
        r.plenum_width_mm = 14.0 + 4.0 * rng.next();
        r.plenum_depth_mm = 14.0 + 4.0 * rng.next();
        r.inlet_length_mm = 10.0 + 4.0 * rng.next();
        let mut p = Problems::default();
        cfg.validate("geometry", Path::new("."), &mut p);
        if !p.is_empty() {
            continue;
        }
        let dev = geometry::build(&cfg, Path::new(".")).expect("valid rig");
        let relative_error = |h: f64| {
            let v = dev.voxelise(h).expect("voxelise");
            v.fluid_volume_m3() / v.analytic_fluid_volume_m3.expect("analytic") - 1.0
        };
        let (coarse, err) = (relative_error(0.5e-3), relative_error(0.25e-3));
        let order = (coarse / err).abs().log2();
        eprintln!("random rig {tested}: relative volume errors {coarse:+.2e} (0.5 mm), {err:+.2e} (0.25 mm), order {order:.2}");
        assert!(order >= 1.3, "rig {:?}: order {order} (errors {coarse}, {err}): the analytic volume is off", cfg.rig);
        assert!(err.abs() < 1e-3, "rig {:?}: relative volume error {err}", cfg.rig);
        tested += 1;
    }
}

/// Law: the CSG distances are exact where the `sdf` module says so and bounds elsewhere: union
/// exact outside (`|d| <=` true depth inside), intersection and difference exact inside
/// (`d <=` true distance outside). Operands: a 12 x 8 x 8 mm box and a coaxial 3 mm-radius
/// cylinder crossing it along x and leaving it (walls of 1 mm left by the difference, thicker
/// than the reference's resolution). Reference: the brute-force distance to each result's
/// exported surface (h = 0.4 mm) with the winding-number sign; as in the rig test the two
/// surfaces differ by less than about h, most near the sharp edges: tolerance h on the exact
/// side and on the bound (measured max errors on the exact side: 0.13 mm union, 0.007 mm
/// intersection, 0.045 mm difference). 250 random points around the operands per operator. A
/// wrong operator (min for max) or a wrong sign in the difference shows as millimetre errors.
#[test]
fn csg_distances_are_exact_where_documented() {
    use dpisim::geometry::{Body, Device, Patch};
    let bx = Shape::Box { bounds: Aabb::new(Vec3::new(-6e-3, -4e-3, -4e-3), Vec3::new(6e-3, 4e-3, 4e-3)), labels: [0; 6] };
    let cyl = Shape::cylinder(Vec3::new(-9e-3, 0.0, 0.0), Vec3::new(9e-3, 0.0, 0.0), 3e-3, FrustumLabels::all(0));
    let domain = Aabb::new(Vec3::repeat(-11e-3), Vec3::repeat(11e-3));
    let h = 0.4e-3;
    let mut rng = Rng(77);
    for (name, shape, exact_inside) in [
        ("union", Shape::Union(vec![bx.clone(), cyl.clone()]), false),
        ("intersection", Shape::Intersection(vec![bx.clone(), cyl.clone()]), true),
        ("difference", Shape::Difference(Box::new(bx.clone()), Box::new(cyl.clone())), true),
    ] {
        let dev = Device {
            body: Body::Csg(shape),
            domain,
            domain_labels: [0; 6],
            patches: vec![Patch { name: "wall".into(), kind: PatchKind::Wall }],
            rig: None,
        };
        let mesh = dev.surface_mesh(h).expect("export");
        mesh.check_closed(name).expect("closed");
        let (mut exact_checked, mut max_err) = (0, 0.0f64);
        // Sample around the operands (a quarter to a half of the points inside each result).
        let around = Aabb::new(Vec3::new(-7e-3, -5e-3, -5e-3), Vec3::new(7e-3, 5e-3, 5e-3));
        for _ in 0..250 {
            let p = rng.in_box(&around);
            let d = dev.fluid(&p).distance_m;
            let reference = brute_force_distance(&mesh, &p);
            let inside = winding_number(&mesh, &p) > 0.5;
            if reference > h {
                assert_eq!(d < 0.0, inside, "{name}: sign at {:?} mm", p * 1e3);
            }
            let exact_here = inside == exact_inside;
            if exact_here {
                let err = (d.abs() - reference).abs();
                max_err = max_err.max(err);
                assert!(err <= h, "{name}: |d| = {} vs reference {} mm at {:?} mm", d.abs() * 1e3, reference * 1e3, p * 1e3);
                exact_checked += 1;
            } else {
                assert!(d.abs() <= reference + h, "{name}: bound violated, |d| = {} > {} mm at {:?} mm", d.abs() * 1e3, reference * 1e3, p * 1e3);
            }
        }
        eprintln!("{name}: {exact_checked} points on the exact side, max error {:.4} mm", max_err * 1e3);
        assert!(exact_checked > 20, "{name}: only {exact_checked} points on the exact side");
    }
}

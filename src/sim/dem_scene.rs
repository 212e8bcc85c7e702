//! The DEM stage of a scene: the carriers, the device walls and the kernels' workspace.
//!
//! Before `t = 0` the scene gets its bed (`carriers.initial`):
//! - `fill`: the dose inserted without overlap in `[carriers.insertion]` (seed `case.seed`), then
//!   stepped under gravity until the kinetic energy is below the `[carriers.settle]` threshold;
//! - `insert`: the same insertion, no settling;
//! - `bed_file`: the bed of an earlier run.
//!
//! The bed is written to `bed.csv` and the run continues *from the bed as written*: positions
//! and diameters, particles at rest, no contact history, a fresh workspace. A run started from
//! that `bed.csv` is therefore the same run, bit for bit (the settled bed's residual motion,
//! below the threshold, and its tangential springs are dropped at the hand-over; the bed re-loads
//! its contacts in the first few steps).
//!
//! Frames: the test rig's cup opens along +y (DESIGN.md §5: chamber floor at y = 0, pipe along
//! +y); a cup *filling* therefore uses gravity along -y (the device upright, mouthpiece up, as
//! the dose is metered), while the inhalation uses the paper's -z. The bed report measures
//! heights along the cup axis from the cup floor for the `cup` region, and along -gravity from
//! the lowest particle otherwise (no container cross-section, so no solid fraction).

use std::sync::Arc;
use std::time::Instant;

use crate::Vec3;
use crate::case::{CARRIER_MATERIAL, Case, DemTimeStep, InitialBed, InsertionRegionKind, WALL_MATERIAL, WallSdfMode};
use crate::dem::{
    self, BedReport, DemParams, DemPipeline, DemState, Insertion, InsertionRegion, ParticleSet, SettleCriterion,
    SettleReport, SphereSpec, StepInfo, WallSet, WallShape,
};
use crate::geometry::{Aabb, RigDimensions};
use crate::io::bed::{BedParticle, BedView};

use super::SimError;
use super::dem_walls::DeviceWalls;

/// Largest number of nodes of a sampled wall grid; a finer request is coarsened to fit.
const MAX_SAMPLED_NODES: f64 = 4.0e6;

/// Where heights of the bed are measured from.
#[derive(Debug, Clone, Copy)]
struct BedFrame {
    up: Vec3,
    floor_m: f64,
    /// Container cross-section normal to `up` (m²), when the container is known.
    cross_section_m2: Option<f64>,
}

/// What happened before `t = 0`.
#[derive(Debug, Clone)]
pub struct DemSetup {
    pub inserted: usize,
    pub insertion_wall_time_s: f64,
    pub settle: Option<SettleReport>,
    pub settle_wall_time_s: f64,
    /// Report of the bed handed to the run (after settling for `fill`).
    pub bed: BedReport,
    pub time_step: DemTimeStep,
    /// Spacing of the sampled wall grid actually used (m), `None` for exact walls.
    pub wall_sample_spacing_m: Option<f64>,
    pub wall_setup_wall_time_s: f64,
}

/// Collision and energy figures of one output interval.
#[derive(Debug, Clone, Copy, Default)]
pub struct DemInterval {
    pub particle_particle_started: u64,
    pub particle_wall_started: u64,
    pub particle_particle_mean_speed_m_s: f64,
    pub particle_wall_mean_speed_m_s: f64,
    /// Mass that left through the outlet in the interval, and over the interval's length.
    pub outlet: crate::observe::OutletInterval,
}

/// The DEM part of a simulation.
pub struct DemScene {
    pub state: DemState,
    pipeline: DemPipeline,
    walls: WallSet,
    pub params: DemParams,
    pub setup: DemSetup,
    frame: BedFrame,
    rig: Option<RigDimensions>,
    /// The device (the fluid domain the carriers may leave, `observe::OutletMonitor`).
    device: Arc<crate::geometry::Device>,
    /// Carriers that left the domain: emitted through the outlet, or lost (`observe`).
    pub outlet: crate::observe::OutletMonitor,
    pub last_step: StepInfo,
    /// Steps and wall time of the run (after the setup).
    pub run_steps: u64,
    pub run_particle_steps: u64,
    pub run_wall_time_s: f64,
}

fn dem_err(e: impl std::fmt::Display) -> SimError {
    SimError::Dem(e.to_string())
}

/// A rotation taking +z to `axis` (normalised).
fn rotation_from_z(axis: Vec3) -> nalgebra::UnitQuaternion<f64> {
    let a = axis.normalize();
    nalgebra::UnitQuaternion::rotation_between(&Vec3::z(), &a)
        .unwrap_or_else(|| nalgebra::UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::PI))
}

impl DemScene {
    /// Builds the walls and the bed (module doc) in the run's `device` (`sim::build`). `bed_csv`:
    /// where to write the bed handed to the run.
    pub fn new(case: &Case, device: Arc<crate::geometry::Device>, base_dir: &std::path::Path, bed_csv: &std::path::Path) -> Result<Self, SimError> {
        let c = &case.carriers;
        let rig = device.rig.clone();
        let coupled = case.fluid.enabled.then(|| case.fluid.dt_max_s / f64::from(c.substeps));
        let time_step = c.time_step(coupled).map_err(dem_err)?;
        let params = c.dem_params(time_step.dt_s).map_err(dem_err)?;
        let mm = 1e-3;
        let d_max = c.diameter_max_um * 1e-6;

        // The region (world frame) and the bed frame.
        let (region, to_world, frame): (InsertionRegion, Option<(Vec3, nalgebra::UnitQuaternion<f64>)>, BedFrame) =
            match c.insertion.region {
                InsertionRegionKind::Cup => {
                    let r = rig.as_ref().ok_or_else(|| dem_err("carriers.insertion.region = \"cup\" needs the test rig"))?;
                    let height = if c.insertion.cup_fill_height_mm > 0.0 {
                        c.insertion.cup_fill_height_mm * mm
                    } else {
                        r.cup_depth_m + r.chamber_height_m
                    };
                    let base = Vec3::new(0.0, -r.cup_depth_m, 0.0);
                    (
                        InsertionRegion::Cylinder { base_centre: Vec3::zeros(), radius_m: r.cup_radius_m, height_m: height },
                        Some((base, rotation_from_z(Vec3::y()))),
                        BedFrame {
                            up: Vec3::y(),
                            floor_m: -r.cup_depth_m,
                            cross_section_m2: Some(std::f64::consts::PI * r.cup_radius_m.powi(2)),
                        },
                    )
                }
                InsertionRegionKind::Box => {
                    let ins = &c.insertion;
                    let lo = Vec3::from(ins.box_min_mm) * mm;
                    let hi = Vec3::from(ins.box_max_mm) * mm;
                    (InsertionRegion::Box { lo, hi }, None, Self::gravity_frame(c.fill_gravity()))
                }
                InsertionRegionKind::Cylinder => {
                    let ins = &c.insertion;
                    (
                        InsertionRegion::Cylinder {
                            base_centre: Vec3::zeros(),
                            radius_m: ins.cylinder_radius_mm * mm,
                            height_m: ins.cylinder_height_mm * mm,
                        },
                        Some((Vec3::from(ins.cylinder_base_centre_mm) * mm, rotation_from_z(Vec3::from(ins.cylinder_axis)))),
                        Self::gravity_frame(c.fill_gravity()),
                    )
                }
            };

        // Walls: exact, or sampled over the bed's neighbourhood (the cup for the rig, the
        // insertion region otherwise), slightly widened.
        let started = Instant::now();
        let sample_box = match (&rig, c.insertion.region) {
            (Some(r), InsertionRegionKind::Cup) => Aabb::new(
                Vec3::new(-r.cup_radius_m, -r.cup_depth_m, -r.cup_radius_m),
                Vec3::new(r.cup_radius_m, 0.0, r.cup_radius_m),
            ),
            _ => region_bounds(&region, to_world),
        };
        // Centres stay inside the fluid: a quarter diameter covers the overlaps.
        let margin = 0.25 * d_max;
        let sample_box = Aabb::new(sample_box.min - Vec3::repeat(margin), sample_box.max + Vec3::repeat(margin));
        let normal_range = 0.5 * d_max;
        let (wall_sdf, spacing) = match c.walls.sdf {
            WallSdfMode::Exact => (DeviceWalls::exact(device.clone(), normal_range), None),
            WallSdfMode::Sampled => {
                let e = sample_box.extent();
                let mut h = c.walls.sample_spacing_um * 1e-6;
                let nodes = |h: f64| (0..3).map(|a| e[a] / h + 2.0).product::<f64>();
                while nodes(h) > MAX_SAMPLED_NODES {
                    h *= 1.25;
                }
                (DeviceWalls::sampled(device.clone(), normal_range, &sample_box, h), Some(h))
            }
        };
        let mut walls = WallSet::new();
        walls.push(WallShape::Sdf(Arc::new(wall_sdf)), WALL_MATERIAL);
        let wall_setup_wall_time_s = started.elapsed().as_secs_f64();

        // The initial particles.
        let started = Instant::now();
        let particles = match c.initial {
            InitialBed::BedFile => {
                let bed = crate::io::bed::read_bed_csv(&base_dir.join(&c.bed_file)).map_err(dem_err)?;
                particles_from_bed(&bed, c.density_kg_m3)
            }
            InitialBed::Fill | InitialBed::Insert => {
                let insertion = Insertion {
                    region,
                    sizes: c.size_distribution(),
                    amount: match c.insertion.count {
                        Some(n) => dem::DoseAmount::Count { particles: n as usize },
                        None => dem::DoseAmount::Mass { kilograms: c.dose_mg * 1e-6 },
                    },
                    density_kg_m3: c.density_kg_m3,
                    material: CARRIER_MATERIAL,
                    seed: case.case.seed,
                    max_attempts_per_particle: c.insertion.max_attempts_per_particle as usize,
                };
                let mut local = ParticleSet::new();
                dem::insert_without_overlap(&mut local, &insertion).map_err(dem_err)?;
                let mut world = ParticleSet::new();
                for i in 0..local.len() {
                    let x = match to_world {
                        Some((origin, rot)) => origin + rot * local.position[i],
                        None => local.position[i],
                    };
                    world.add_sphere(SphereSpec::at_rest(x, local.radius[i], c.density_kg_m3, CARRIER_MATERIAL));
                }
                world
            }
        };
        let inserted = particles.len();
        let insertion_wall_time_s = started.elapsed().as_secs_f64();
        // The step against the actual particles (a bed file may hold smaller ones).
        dem::check_time_step(&particles, &walls, &params, c.max_impact_speed_m_s, c.rayleigh_fraction).map_err(dem_err)?;

        let mut state = DemState::new(particles);
        let mut pipeline = DemPipeline::new();
        let started = Instant::now();
        let (settle, settled_info) = if c.initial == InitialBed::Fill {
            let g = c.fill_gravity().norm();
            let p = &state.particles;
            let lift_energy: f64 = (0..p.len()).map(|i| p.mass[i] * g * 2.0 * p.radius[i]).sum();
            let relative = match c.settle.kinetic_energy_threshold_j {
                Some(e) if lift_energy > 0.0 => e / lift_energy,
                _ => c.settle.relative_kinetic_energy,
            };
            let criterion = SettleCriterion {
                relative_kinetic_energy: relative,
                max_steps: (c.settle.max_time_s / params.dt_s).ceil().max(1.0) as u64,
                check_every: c.settle.check_every_steps,
            };
            let fill_params = DemParams { gravity_m_s2: c.fill_gravity(), ..params.clone() };
            let report = dem::settle(&mut pipeline, &mut state, &walls, &fill_params, &criterion).map_err(dem_err)?;
            (Some(report), Some(report.last_step))
        } else {
            (None, None)
        };
        let settle_wall_time_s = started.elapsed().as_secs_f64();

        // Hand-over: the bed as written.
        let bed: Vec<BedParticle> = bed_of(&state.particles);
        crate::io::bed::write_bed_csv(bed_csv, &bed).map_err(dem_err)?;
        let report_state = state.clone();
        let mut state = DemState::new(particles_from_bed(&bed, c.density_kg_m3));
        let launch = Vec3::from(c.initial_velocity_m_s);
        state.particles.velocity.iter_mut().for_each(|v| *v = launch);
        let pipeline = DemPipeline::new();
        let outlet = crate::observe::OutletMonitor::new(&device);

        let mut scene = Self {
            state,
            pipeline,
            walls,
            params,
            setup: DemSetup {
                inserted,
                insertion_wall_time_s,
                settle,
                settle_wall_time_s,
                bed: BedReport {
                    particles: 0,
                    mass_kg: 0.0,
                    fill_height_m: 0.0,
                    solid_fraction_below_fill_height: 0.0,
                    solid_fraction_core: None,
                    max_overlap_over_diameter: 0.0,
                    coordination_number: 0.0,
                },
                time_step,
                wall_sample_spacing_m: spacing,
                wall_setup_wall_time_s,
            },
            frame,
            rig,
            device,
            outlet,
            last_step: StepInfo::default(),
            run_steps: 0,
            run_particle_steps: 0,
            run_wall_time_s: 0.0,
        };
        scene.setup.bed = scene.bed_report(&report_state, &settled_info.unwrap_or_default());
        Ok(scene)
    }

    fn gravity_frame(g: Vec3) -> BedFrame {
        let up = if g.norm() > 0.0 { -g.normalize() } else { Vec3::z() };
        BedFrame { up, floor_m: f64::NAN, cross_section_m2: None }
    }

    /// The bed report of `state` in the scene's frame (heights along `up`).
    fn bed_report(&self, state: &DemState, info: &StepInfo) -> BedReport {
        let mut s = state.clone();
        let up = self.frame.up;
        for x in &mut s.particles.position {
            let h = x.dot(&up);
            *x = Vec3::new(0.0, 0.0, h);
        }
        let floor = if self.frame.floor_m.is_finite() {
            self.frame.floor_m
        } else {
            s.particles.position.iter().zip(&s.particles.radius).map(|(x, r)| x.z - r).fold(f64::INFINITY, f64::min)
        };
        let area = self.frame.cross_section_m2.unwrap_or(f64::NAN);
        let mut report = dem::bed_report(&s, floor, area, info);
        if self.frame.cross_section_m2.is_none() {
            report.solid_fraction_below_fill_height = f64::NAN;
            report.solid_fraction_core = None;
        }
        report
    }

    /// Report of the bed handed to the run, completed with the contacts of the run's first step
    /// when there was no settling (its overlaps and coordination are those of the loaded bed).
    pub fn complete_bed_report(&mut self) {
        if self.setup.settle.is_none() && self.run_steps == 1 {
            let info = self.last_step;
            let s = self.state.clone();
            self.setup.bed = self.bed_report(&s, &info);
        }
    }

    /// Steps until the DEM clock reaches `t_s` (whole steps, the last ending within half a step
    /// of `t_s`). After each step the carriers whose centre left the fluid domain are removed
    /// and tallied, as emitted (outlet) or lost (`observe::OutletMonitor`).
    pub fn advance_to(&mut self, t_s: f64) -> Result<(), SimError> {
        let started = Instant::now();
        let dt = self.params.dt_s;
        let result = (|| {
            while self.state.time_s < t_s - 0.5 * dt {
                self.last_step = self.pipeline.step(&mut self.state, &self.walls, &self.params)?;
                self.outlet.remove_departed(&mut self.state.particles, self.state.time_s, &self.device);
                self.run_steps += 1;
                self.run_particle_steps += self.state.particles.len() as u64;
                if self.run_steps == 1 {
                    self.complete_bed_report();
                }
            }
            Ok::<(), dem::DemError>(())
        })();
        self.run_wall_time_s += started.elapsed().as_secs_f64();
        result.map_err(dem_err)
    }

    /// Moves the DEM clock to `t_s` without stepping: the bed held in place (behind a closed dose
    /// protector) while the fluid sees it.
    pub fn hold_to(&mut self, t_s: f64) {
        self.state.time_s = self.state.time_s.max(t_s);
    }

    /// Collisions and outlet crossings of the interval that ends now, at the output time `t_s`
    /// (and a new interval begins).
    pub fn take_interval(&mut self, t_s: f64) -> DemInterval {
        let c = self.state.collisions.take_interval();
        DemInterval {
            outlet: self.outlet.take_interval(t_s),
            particle_particle_started: c.particle_particle.started,
            particle_wall_started: c.particle_wall.started,
            particle_particle_mean_speed_m_s: c.particle_particle.mean_normal_speed_m_s().unwrap_or(0.0),
            particle_wall_mean_speed_m_s: c.particle_wall.mean_normal_speed_m_s().unwrap_or(0.0),
        }
    }

    pub fn bed(&self) -> Vec<BedParticle> {
        bed_of(&self.state.particles)
    }

    /// Side and top views for the bed PNG: for the rig, the cup axis (+y) up with the cup and
    /// chamber floor outlined; otherwise -gravity up, no outline.
    pub fn views(&self) -> Vec<BedView> {
        let up = self.frame.up;
        let h = if up.cross(&Vec3::x()).norm() > 1e-6 { Vec3::x() } else { Vec3::y() };
        let depth = h.cross(&up);
        let mut side = BedView {
            title: "side view".into(),
            horizontal: h,
            vertical: up,
            h_label: axis_label(&h),
            v_label: axis_label(&up),
            outline: vec![],
        };
        let mut top = BedView {
            title: "top view (looking down)".into(),
            horizontal: h,
            vertical: -depth,
            h_label: axis_label(&h),
            v_label: axis_label(&(-depth)),
            outline: vec![],
        };
        if let (Some(r), true) = (&self.rig, up == Vec3::y()) {
            let (rc, dc) = (r.cup_radius_m, r.cup_depth_m);
            let floor = (rc + 1.5e-3).min(r.chamber_radius_m);
            side.title = "side view (cup axis up)".into();
            side.outline = vec![vec![(-floor, 0.0), (-rc, 0.0), (-rc, -dc), (rc, -dc), (rc, 0.0), (floor, 0.0)]];
            top.outline = vec![(0..=64).map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 64.0;
                (rc * a.cos(), rc * a.sin())
            }).collect()];
        }
        vec![side, top]
    }
}

fn axis_label(v: &Vec3) -> &'static str {
    let names = [("x (mm)", Vec3::x()), ("y (mm)", Vec3::y()), ("z (mm)", Vec3::z()), ("-x (mm)", -Vec3::x()), ("-y (mm)", -Vec3::y()), ("-z (mm)", -Vec3::z())];
    names.iter().find(|(_, a)| (a - v).norm() < 1e-9).map_or("along the view axis (mm)", |(n, _)| n)
}

fn bed_of(p: &ParticleSet) -> Vec<BedParticle> {
    (0..p.len()).map(|i| BedParticle { id: p.id[i], position: p.position[i], diameter_m: 2.0 * p.radius[i] }).collect()
}

/// Particles at rest from a bed (ids renumbered 0.. in file order).
fn particles_from_bed(bed: &[BedParticle], density_kg_m3: f64) -> ParticleSet {
    let mut p = ParticleSet::new();
    for b in bed {
        p.add_sphere(SphereSpec::at_rest(b.position, 0.5 * b.diameter_m, density_kg_m3, CARRIER_MATERIAL));
    }
    p
}

/// Bounding box of an insertion region placed in the world.
fn region_bounds(region: &InsertionRegion, to_world: Option<(Vec3, nalgebra::UnitQuaternion<f64>)>) -> Aabb {
    let corners: Vec<Vec3> = match *region {
        InsertionRegion::Box { lo, hi } => (0..8).map(|k| Vec3::new(if k & 1 == 0 { lo.x } else { hi.x }, if k & 2 == 0 { lo.y } else { hi.y }, if k & 4 == 0 { lo.z } else { hi.z })).collect(),
        InsertionRegion::Cylinder { base_centre, radius_m, height_m } => (0..8)
            .map(|k| {
                base_centre
                    + Vec3::new(if k & 1 == 0 { -radius_m } else { radius_m }, if k & 2 == 0 { -radius_m } else { radius_m }, if k & 4 == 0 { 0.0 } else { height_m })
            })
            .collect(),
    };
    let world: Vec<Vec3> = corners.iter().map(|c| match to_world { Some((o, r)) => o + r * c, None => *c }).collect();
    let lo = world.iter().fold(Vec3::repeat(f64::INFINITY), |a, c| a.inf(c));
    let hi = world.iter().fold(Vec3::repeat(f64::NEG_INFINITY), |a, c| a.sup(c));
    Aabb::new(lo, hi)
}

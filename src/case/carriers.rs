//! `[carriers]`: the lactose carrier dose and its DEM scene (paper §2.2.2, Table 3).
//!
//! The enums here are the *file-format layer* only: they spell the choices in snake_case for the
//! case file (`normal = "hertz"`, `rolling = "cdt"`) and carry no physics. The one place where
//! they become the DEM module's own types is [`CarriersConfig::contact_model`],
//! [`CarriersConfig::material_table`] and [`CarriersConfig::size_distribution`]; the kernels only
//! ever see [`crate::dem::ContactModel`] and [`crate::dem::MaterialTable`].
//!
//! ```toml
//! [carriers]
//! dose_mg = 10.0
//! gravity_m_s2 = [0.0, -9.81, 0.0]   # device upright while the cup is filled
//! # dt_s = 2e-6                      # default: rayleigh_fraction x min(Rayleigh, Hertz time)
//! initial = "fill"                   # "fill" | "insert" | "bed_file"
//! [carriers.insertion]
//! region = "cup"                     # "cup" | "box" | "cylinder"
//! [carriers.settle]
//! relative_kinetic_energy = 1e-4
//! max_time_s = 0.5
//! ```
//!
//! ## Time step
//! Without `dt_s`, a DEM-only scene steps at `rayleigh_fraction × min(T_R, t_H)`, the Rayleigh
//! time of the smallest carrier and the Hertz contact time of two smallest carriers (or one on a
//! wall) at `max_impact_speed_m_s` (the paper's rule of thumb, 20 %); a coupled scene at
//! `fluid.dt_max_s / substeps` (the paper's dt_CFD / 10). Any step, given or derived, above
//! `rayleigh_fraction × min(T_R, t_H)` is refused when the case is loaded, with both times in
//! the message (`dem::check_time_step`).
//!
//! ## Materials
//! Material 0 is the carrier, material 1 the device wall; the particle-particle coefficients are
//! the pair (0, 0), the particle-wall ones (0, 1) (and (1, 1), never used).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::problems::{Problems, join};
use crate::Vec3;
use crate::dem;

/// Diameter distribution between the bounds (file format of [`dem::SizeWeighting`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SizeDistribution {
    /// Log-normal by number truncated to the bounds, median `log_normal_median_um` and
    /// geometric standard deviation `log_normal_geometric_std` of the untruncated parent
    /// (`dem::sizes`).
    LogNormalByNumber,
    /// Diameters uniform between the bounds, by particle count.
    UniformByNumber,
    /// Diameters uniform between the bounds, by mass.
    UniformByMass,
}

/// File format of [`dem::NormalModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalModel {
    Hertz,
    /// Linear spring, for tests; stiffness from `hooke_characteristic_speed_m_s`.
    Hooke,
}

/// File format of [`dem::TangentialModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TangentialModel {
    /// Mindlin spring with history and Coulomb limit.
    Mindlin,
}

/// File format of [`dem::DampingModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DampingModel {
    /// Damping from the restitution coefficient such that the realised restitution equals it
    /// (with the force clipped, the clipped contact's damping; `dem::contact`).
    FromRestitution,
    /// LIGGGHTS' `hertz` damping `β = ln e / sqrt(ln² e + π²)` whatever the clipping: with the
    /// force clipped (LIGGGHTS `limitForce on`) the realised restitution is higher, 0.55 for 0.5.
    LiggghtsBeta,
}

/// File format of [`dem::RollingModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollingModel {
    None,
    /// Constant directional torque (the paper's choice).
    Cdt,
    /// Elastic-plastic spring-dashpot, damping ratio `epsd_viscous_damping_ratio`.
    Epsd,
}

/// File format of [`dem::CohesionModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CohesionModel {
    /// The paper's runs: no cohesion.
    None,
    /// Simplified JKR with the pair's `cohesion_energy_density_j_m3`.
    SimplifiedJkr,
}

/// `[carriers.contact]`: one slot per mechanism (LIGGGHTS `pair_style gran model hertz tangential
/// history rolling_friction cdt`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// `hertz` | `hooke`. Default `hertz`.
    pub normal: NormalModel,
    /// `from_restitution` | `liggghts_beta`. Default `from_restitution` (a sphere rebounds at the
    /// restitution given, clipped or not).
    pub damping: DampingModel,
    /// `mindlin`. Default `mindlin`.
    pub tangential: TangentialModel,
    /// `none` | `cdt` | `epsd`. Default `cdt`.
    pub rolling: RollingModel,
    /// `none` | `simplified_jkr`. Default `none`.
    pub cohesion: CohesionModel,
    /// Whether the damped normal force may pull the spheres together just before separation.
    /// Default false: clipped at zero, no attraction (LIGGGHTS `limitForce on`; with
    /// `damping = "from_restitution"` the damping is chosen so that the rebound is still `e`).
    pub allow_attractive_normal_force: bool,
    /// Impact speed at which a `hooke` contact has the Hertz maximum overlap, m/s. Default 1.
    pub hooke_characteristic_speed_m_s: f64,
    /// Viscous damping ratio of `epsd` rolling resistance. Default 0.3.
    pub epsd_viscous_damping_ratio: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            normal: NormalModel::Hertz,
            damping: DampingModel::FromRestitution,
            tangential: TangentialModel::Mindlin,
            rolling: RollingModel::Cdt,
            cohesion: CohesionModel::None,
            allow_attractive_normal_force: false,
            hooke_characteristic_speed_m_s: 1.0,
            epsd_viscous_damping_ratio: 0.3,
        }
    }
}

/// Interaction coefficients of one pair kind (particle-particle or particle-wall).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PairConfig {
    /// Coefficient of restitution, [0.001, 1]: the realised ratio of rebound to impact normal
    /// speed. Default 0.5 (the paper's figures).
    pub restitution: f64,
    /// Coulomb sliding friction coefficient. Default 0.8.
    pub sliding_friction: f64,
    /// Rolling friction coefficient. Default 0.8.
    pub rolling_friction: f64,
    /// Cohesion energy density of simplified JKR, J/m^3. Default 0.
    pub cohesion_energy_density_j_m3: f64,
}

impl Default for PairConfig {
    fn default() -> Self {
        Self { restitution: 0.5, sliding_friction: 0.8, rolling_friction: 0.8, cohesion_energy_density_j_m3: 0.0 }
    }
}

impl PairConfig {
    fn validate(&self, at: &str, p: &mut Problems) {
        // e = 0 makes the LIGGGHTS damping coefficient infinite; e > 1 creates energy.
        p.in_range(at, "restitution", self.restitution, dem::contact::MIN_RESTITUTION, 1.0);
        p.in_range(at, "sliding_friction", self.sliding_friction, 0.0, 10.0);
        p.in_range(at, "rolling_friction", self.rolling_friction, 0.0, 10.0);
        p.non_negative(at, "cohesion_energy_density_j_m3", self.cohesion_energy_density_j_m3);
    }

    fn properties(&self) -> dem::InteractionProperties {
        dem::InteractionProperties {
            restitution: self.restitution,
            sliding_friction: self.sliding_friction,
            rolling_friction: self.rolling_friction,
            cohesion_energy_density_j_m3: self.cohesion_energy_density_j_m3,
        }
    }
}

/// Where the carriers of a DEM scene come from before `t = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialBed {
    /// Insert the dose without overlap (`[carriers.insertion]`) and settle it under gravity
    /// (`[carriers.settle]`); the settled bed is saved as `bed.csv` in the output folder.
    Fill,
    /// Insert the dose at rest and start at once, no settling (granular tests: a drop).
    Insert,
    /// Load the bed of an earlier run from `bed_file` (`bed.csv`: id, position, diameter).
    BedFile,
}

/// Shape of the insertion region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InsertionRegionKind {
    /// The test rig's dose cup: the cylinder over the cup's cross-section, from the cup floor
    /// along the cup axis (+y) up to `cup_fill_height_mm` (test rig only).
    Cup,
    /// The box `[box_min_mm, box_max_mm]`.
    Box,
    /// The cylinder of `cylinder_radius_mm` from `cylinder_base_centre_mm` along
    /// `cylinder_axis` by `cylinder_height_mm`.
    Cylinder,
}

/// `[carriers.insertion]`: how the dose is put in before settling (random sequential addition,
/// no overlaps, every sphere entirely inside the region; seeded by `case.seed`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InsertionConfig {
    /// `cup` | `box` | `cylinder`. Default `cup`.
    pub region: InsertionRegionKind,
    /// Height of the `cup` region above the cup floor, mm. Default 0: up to the chamber top
    /// (cup depth + chamber height; 8 mm for the default rig, so the 10 mg dose is inserted at a
    /// solid fraction of ~7 % and falls at most 8 mm).
    pub cup_fill_height_mm: f64,
    /// Lower corner of the `box` region, mm. Default [-1, -1, -1].
    pub box_min_mm: [f64; 3],
    /// Upper corner of the `box` region, mm. Default [1, 1, 1].
    pub box_max_mm: [f64; 3],
    /// Centre of the base disc of the `cylinder` region, mm. Default [0, 0, 0].
    pub cylinder_base_centre_mm: [f64; 3],
    /// Axis direction of the `cylinder` region (normalised here). Default [0, 0, 1].
    pub cylinder_axis: [f64; 3],
    /// Radius of the `cylinder` region, mm. Default 1.
    pub cylinder_radius_mm: f64,
    /// Height of the `cylinder` region, mm. Default 2.
    pub cylinder_height_mm: f64,
    /// Number of particles; when given the dose is by count and `carriers.dose_mg` is not used.
    /// Default: not given (dose by mass).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub count: Option<u64>,
    /// Random positions tried per particle before the region counts as full. Default 10000.
    pub max_attempts_per_particle: u64,
}

impl Default for InsertionConfig {
    fn default() -> Self {
        Self {
            region: InsertionRegionKind::Cup,
            cup_fill_height_mm: 0.0,
            box_min_mm: [-1.0; 3],
            box_max_mm: [1.0; 3],
            cylinder_base_centre_mm: [0.0; 3],
            cylinder_axis: [0.0, 0.0, 1.0],
            cylinder_radius_mm: 1.0,
            cylinder_height_mm: 2.0,
            count: None,
            max_attempts_per_particle: 10_000,
        }
    }
}

impl InsertionConfig {
    fn validate(&self, at: &str, p: &mut Problems) {
        p.non_negative(at, "cup_fill_height_mm", self.cup_fill_height_mm);
        match self.region {
            InsertionRegionKind::Cup => {}
            InsertionRegionKind::Box => {
                for k in 0..3 {
                    let (lo, hi) = (self.box_min_mm[k], self.box_max_mm[k]);
                    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                        p.push(join(at, "box_max_mm"), format!("finite corners with box_min_mm < box_max_mm on every axis (axis {k})"), format!("{lo} .. {hi}"));
                    }
                }
            }
            InsertionRegionKind::Cylinder => {
                p.positive(at, "cylinder_radius_mm", self.cylinder_radius_mm);
                p.positive(at, "cylinder_height_mm", self.cylinder_height_mm);
                let a = Vec3::from(self.cylinder_axis);
                if !(a.iter().all(|v| v.is_finite()) && a.norm() > 0.0) {
                    p.push(join(at, "cylinder_axis"), "a finite non-zero vector", format!("{:?}", self.cylinder_axis));
                }
                if self.cylinder_base_centre_mm.iter().any(|v| !v.is_finite()) {
                    p.push(join(at, "cylinder_base_centre_mm"), "finite coordinates", format!("{:?}", self.cylinder_base_centre_mm));
                }
            }
        }
        if self.count == Some(0) {
            p.push(join(at, "count"), "an integer >= 1", 0);
        }
        if self.max_attempts_per_particle == 0 {
            p.push(join(at, "max_attempts_per_particle"), "an integer >= 1", 0);
        }
    }
}

/// `[carriers.settle]`: when a filled bed counts as settled (`initial = "fill"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    /// Settled when the translational kinetic energy is below this fraction of `Σ m g d` (the
    /// energy of lifting every particle by its own diameter; rotation is left out because no
    /// contact law resists spin about the contact normal, see `dem::settle`). Default 1e-4 (a
    /// mean speed of ~0.7 mm/s for 280 um carriers).
    pub relative_kinetic_energy: f64,
    /// Absolute translational kinetic-energy threshold, J; when given it replaces
    /// `relative_kinetic_energy`.
    /// Default: not given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kinetic_energy_threshold_j: Option<f64>,
    /// Simulated settling time after which the fill fails as not settled, s. Default 0.5.
    pub max_time_s: f64,
    /// Steps between two checks of the criterion. Default 500.
    pub check_every_steps: u64,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self { relative_kinetic_energy: 1e-4, kinetic_energy_threshold_j: None, max_time_s: 0.5, check_every_steps: 500 }
    }
}

impl SettleConfig {
    fn validate(&self, at: &str, p: &mut Problems) {
        p.positive(at, "relative_kinetic_energy", self.relative_kinetic_energy);
        if let Some(e) = self.kinetic_energy_threshold_j {
            p.positive(at, "kinetic_energy_threshold_j", e);
        }
        p.positive(at, "max_time_s", self.max_time_s);
        if self.check_every_steps == 0 {
            p.push(join(at, "check_every_steps"), "an integer >= 1", 0);
        }
    }
}

/// How the particles see the device walls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallSdfMode {
    /// The device's wall distance evaluated at every contact check (CSG or mesh), normal by
    /// central differences.
    Exact,
    /// A trilinear signed-distance grid sampled once over the insertion region (and the cup),
    /// exact outside it.
    Sampled,
}

/// `[carriers.walls]`: the device walls as DEM walls (material 1: `wall_young_modulus_pa`,
/// `wall_poisson_ratio`, `[carriers.particle_wall]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WallsConfig {
    /// `sampled` | `exact`. Default `sampled` (faster; see ARCHITECTURE.md for the measurement).
    pub sdf: WallSdfMode,
    /// Node spacing of the sampled grid, um. Default 25 (distance error ~h²/(8 ρ) ≈ 0.04 um on
    /// the 2 mm cup radius, below the ~0.1 um static overlaps).
    pub sample_spacing_um: f64,
}

impl Default for WallsConfig {
    fn default() -> Self {
        Self { sdf: WallSdfMode::Sampled, sample_spacing_um: 25.0 }
    }
}

/// `[carriers]`: the lactose carrier dose (paper §2.2.2, Table 3) and its DEM scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CarriersConfig {
    /// Simulate carriers at all. Default true.
    pub enabled: bool,
    /// Dose mass, mg. Default 10.
    pub dose_mg: f64,
    /// Smallest carrier diameter, um. Default 212.
    pub diameter_min_um: f64,
    /// Largest carrier diameter, um. Default 355.
    pub diameter_max_um: f64,
    /// `log_normal_by_number` | `uniform_by_number` | `uniform_by_mass`. Default
    /// `log_normal_by_number`: the paper's dose (10 mg ≈ 800 particles, mean ≈ 240 um) as a
    /// log-normal by number truncated to the bounds, median 165 um and geometric standard
    /// deviation 1.3 of the parent: number mean 244.3 um, 824 particles in 10 mg (`dem::sizes`;
    /// `uniform_by_number` has a mean of 283.5 um and gives ~530).
    pub size_distribution: SizeDistribution,
    /// Median of the untruncated log-normal parent (`log_normal_by_number`), um. Default 165.
    pub log_normal_median_um: f64,
    /// Geometric standard deviation σ_g of the parent (`log_normal_by_number`), > 1. Default 1.3.
    pub log_normal_geometric_std: f64,
    /// Particle density, kg/m^3. Default 1525.
    pub density_kg_m3: f64,
    /// Particle Young modulus, Pa. Default 5e6.
    pub young_modulus_pa: f64,
    /// Particle Poisson ratio. Default 0.45.
    pub poisson_ratio: f64,
    /// Wall Young modulus, Pa. Default 1e7.
    pub wall_young_modulus_pa: f64,
    /// Wall Poisson ratio. Default 0.45.
    pub wall_poisson_ratio: f64,
    /// DEM sub-steps per fluid step. Default 10 (dt_DEM = dt_CFD / 10, the paper's choice).
    pub substeps: u32,
    /// Gravity, m/s^2. Default [0, 0, -9.81] (the paper: pipe horizontal, gravity along -z).
    pub gravity_m_s2: [f64; 3],
    /// Gravity while the bed is filled and settled before t = 0, m/s^2: the device held as the
    /// dose is metered, e.g. [0, -9.81, 0] for the test rig upright (its cup opens along +y), so
    /// the dose settles into the cup and not against the side the inhalation's gravity points
    /// to. Default: not given, `gravity_m_s2`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fill_gravity_m_s2: Option<[f64; 3]>,
    /// Velocity every carrier starts the run with at t = 0 (after the bed is built), m/s.
    /// Default [0, 0, 0] (at rest). A bed launched this way is not the bed of `bed.csv` (which
    /// holds no velocities): a run from that file starts at rest.
    pub initial_velocity_m_s: [f64; 3],
    /// DEM time step, s. Default: not given, then `rayleigh_fraction × min(T_R, t_H)` without
    /// fluid and `fluid.dt_max_s / substeps` with it (module doc).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dt_s: Option<f64>,
    /// Largest DEM step as a fraction of min(Rayleigh time, Hertz time); also the default step's
    /// fraction. Default 0.2 (the paper's rule of thumb).
    pub rayleigh_fraction: f64,
    /// Impact speed at which the Hertz contact time is taken, m/s. Default 40 (the paper's
    /// largest slip velocity: the fastest carriers).
    pub max_impact_speed_m_s: f64,
    /// A carrier faster than this stops the run (a blown-up contact), m/s. Default 100.
    pub abort_speed_m_s: f64,
    /// Where the carriers come from: `fill` | `insert` | `bed_file`. Default `fill`.
    pub initial: InitialBed,
    /// The bed to load with `initial = "bed_file"` (a `bed.csv` written by an earlier run;
    /// relative to the case file). Default "".
    pub bed_file: String,
    pub insertion: InsertionConfig,
    pub settle: SettleConfig,
    pub walls: WallsConfig,
    pub contact: ContactConfig,
    pub particle_particle: PairConfig,
    pub particle_wall: PairConfig,
}

impl Default for CarriersConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dose_mg: 10.0,
            diameter_min_um: 212.0,
            diameter_max_um: 355.0,
            size_distribution: SizeDistribution::LogNormalByNumber,
            log_normal_median_um: 165.0,
            log_normal_geometric_std: 1.3,
            density_kg_m3: 1525.0,
            young_modulus_pa: 5e6,
            poisson_ratio: 0.45,
            wall_young_modulus_pa: 1e7,
            wall_poisson_ratio: 0.45,
            substeps: 10,
            gravity_m_s2: [0.0, 0.0, -9.81],
            fill_gravity_m_s2: None,
            initial_velocity_m_s: [0.0; 3],
            dt_s: None,
            rayleigh_fraction: 0.2,
            max_impact_speed_m_s: 40.0,
            abort_speed_m_s: 100.0,
            initial: InitialBed::Fill,
            bed_file: String::new(),
            insertion: InsertionConfig::default(),
            settle: SettleConfig::default(),
            walls: WallsConfig::default(),
            contact: ContactConfig::default(),
            particle_particle: PairConfig::default(),
            particle_wall: PairConfig::default(),
        }
    }
}

/// Material index of the carriers in [`CarriersConfig::material_table`].
pub const CARRIER_MATERIAL: usize = 0;
/// Material index of the device walls.
pub const WALL_MATERIAL: usize = 1;

/// The DEM step of a case and the limits it was checked against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemTimeStep {
    pub dt_s: f64,
    pub rayleigh_time_s: f64,
    pub hertz_time_s: f64,
    /// Where `dt_s` came from: `"dt_s"`, `"rayleigh_fraction"` or `"fluid.dt_max_s / substeps"`.
    pub source: &'static str,
}

impl CarriersConfig {
    /// Ranges and cross-field rules; `coupled_dt_s` is `fluid.dt_max_s / substeps` when the
    /// fluid is on (the step a coupled scene takes without `dt_s`).
    pub fn validate(&self, at: &str, base_dir: &Path, fluid_dt_max_s: Option<f64>, p: &mut Problems) {
        let before = p.0.len();
        p.positive(at, "dose_mg", self.dose_mg);
        p.positive(at, "diameter_min_um", self.diameter_min_um);
        p.positive(at, "diameter_max_um", self.diameter_max_um);
        if self.diameter_min_um > self.diameter_max_um {
            p.push(
                join(at, "diameter_max_um"),
                format!("a value >= diameter_min_um = {}", self.diameter_min_um),
                self.diameter_max_um,
            );
        }
        p.positive(at, "log_normal_median_um", self.log_normal_median_um);
        p.in_range(at, "log_normal_geometric_std", self.log_normal_geometric_std, 1.01, 10.0);
        p.positive(at, "density_kg_m3", self.density_kg_m3);
        p.positive(at, "young_modulus_pa", self.young_modulus_pa);
        p.in_range(at, "poisson_ratio", self.poisson_ratio, -0.99, 0.5);
        p.positive(at, "wall_young_modulus_pa", self.wall_young_modulus_pa);
        p.in_range(at, "wall_poisson_ratio", self.wall_poisson_ratio, -0.99, 0.5);
        if self.substeps == 0 {
            p.push(join(at, "substeps"), "an integer >= 1", 0);
        }
        if self.gravity_m_s2.iter().any(|g| !g.is_finite()) {
            p.push(join(at, "gravity_m_s2"), "finite components", format!("{:?}", self.gravity_m_s2));
        }
        if self.fill_gravity_m_s2.is_some_and(|g| g.iter().any(|g| !g.is_finite())) {
            p.push(join(at, "fill_gravity_m_s2"), "finite components", format!("{:?}", self.fill_gravity_m_s2));
        }
        if self.initial_velocity_m_s.iter().any(|v| !v.is_finite()) {
            p.push(join(at, "initial_velocity_m_s"), "finite components", format!("{:?}", self.initial_velocity_m_s));
        }
        if self.initial == InitialBed::Fill
            && self.settle.kinetic_energy_threshold_j.is_none()
            && self.fill_gravity().iter().all(|g| *g == 0.0)
        {
            p.push(
                join(at, if self.fill_gravity_m_s2.is_some() { "fill_gravity_m_s2" } else { "gravity_m_s2" }),
                "non-zero gravity for initial = \"fill\" (the settle threshold is relative to Σ m g d), or settle.kinetic_energy_threshold_j",
                "[0, 0, 0]",
            );
        }
        if let Some(dt) = self.dt_s {
            p.positive(at, "dt_s", dt);
        }
        p.in_range(at, "rayleigh_fraction", self.rayleigh_fraction, 1e-6, 1.0);
        p.positive(at, "max_impact_speed_m_s", self.max_impact_speed_m_s);
        p.positive(at, "abort_speed_m_s", self.abort_speed_m_s);
        p.positive(&join(at, "contact"), "hooke_characteristic_speed_m_s", self.contact.hooke_characteristic_speed_m_s);
        p.non_negative(&join(at, "contact"), "epsd_viscous_damping_ratio", self.contact.epsd_viscous_damping_ratio);
        self.particle_particle.validate(&join(at, "particle_particle"), p);
        self.particle_wall.validate(&join(at, "particle_wall"), p);
        self.insertion.validate(&join(at, "insertion"), p);
        self.settle.validate(&join(at, "settle"), p);
        p.positive(&join(at, "walls"), "sample_spacing_um", self.walls.sample_spacing_um);
        if self.enabled && self.initial == InitialBed::BedFile {
            if self.bed_file.trim().is_empty() {
                p.push(join(at, "bed_file"), "a bed.csv path when initial = \"bed_file\"", "\"\"");
            } else {
                p.file_exists(at, "bed_file", &base_dir.join(&self.bed_file));
            }
        }
        // The time step needs valid materials and sizes: check it only when those are fine.
        if self.enabled && p.0.len() == before {
            let coupled = fluid_dt_max_s.map(|dt| dt / f64::from(self.substeps));
            if let Err(e) = self.time_step(coupled) {
                let found = self.dt_s.or(coupled).map_or("?".to_string(), |dt| format!("{dt:e} s"));
                let key = if self.dt_s.is_some() { "dt_s" } else { "substeps" };
                p.push(join(at, key), format!("a DEM step the materials allow ({e})"), found);
            }
        }
    }

    /// The contact model of the kernels.
    pub fn contact_model(&self) -> dem::ContactModel {
        let c = &self.contact;
        dem::ContactModel {
            normal: match c.normal {
                NormalModel::Hertz => dem::NormalModel::Hertz,
                NormalModel::Hooke => dem::NormalModel::Hooke { characteristic_speed_m_s: c.hooke_characteristic_speed_m_s },
            },
            damping: match c.damping {
                DampingModel::FromRestitution => dem::DampingModel::FromRestitution,
                DampingModel::LiggghtsBeta => dem::DampingModel::LiggghtsBeta,
            },
            tangential: match c.tangential {
                TangentialModel::Mindlin => dem::TangentialModel::MindlinHistory,
            },
            rolling: match c.rolling {
                RollingModel::None => dem::RollingModel::None,
                RollingModel::Cdt => dem::RollingModel::Cdt,
                RollingModel::Epsd => dem::RollingModel::Epsd { viscous_damping_ratio: c.epsd_viscous_damping_ratio },
            },
            cohesion: match c.cohesion {
                CohesionModel::None => dem::CohesionModel::None,
                CohesionModel::SimplifiedJkr => dem::CohesionModel::SimplifiedJkr,
            },
            attraction: if c.allow_attractive_normal_force {
                dem::NormalAttraction::Allowed
            } else {
                dem::NormalAttraction::ClippedAtZero
            },
        }
    }

    /// Carrier (0) and wall (1) materials with the particle-particle and particle-wall pairs.
    pub fn material_table(&self) -> Result<dem::MaterialTable, dem::MaterialError> {
        let pw = self.particle_wall.properties();
        dem::MaterialTable::new(
            vec![
                dem::Material { young_modulus_pa: self.young_modulus_pa, poisson_ratio: self.poisson_ratio },
                dem::Material { young_modulus_pa: self.wall_young_modulus_pa, poisson_ratio: self.wall_poisson_ratio },
            ],
            &[(0, 0, self.particle_particle.properties()), (0, 1, pw), (1, 1, pw)],
        )
    }

    /// The diameter distribution, SI.
    pub fn size_distribution(&self) -> dem::SizeDistribution {
        dem::SizeDistribution {
            min_diameter_m: self.diameter_min_um * 1e-6,
            max_diameter_m: self.diameter_max_um * 1e-6,
            weighting: match self.size_distribution {
                SizeDistribution::LogNormalByNumber => dem::SizeWeighting::LogNormalByNumber {
                    median_diameter_m: self.log_normal_median_um * 1e-6,
                    geometric_std: self.log_normal_geometric_std,
                },
                SizeDistribution::UniformByNumber => dem::SizeWeighting::ByNumber,
                SizeDistribution::UniformByMass => dem::SizeWeighting::ByMass,
            },
        }
    }

    pub fn gravity(&self) -> Vec3 {
        Vec3::from(self.gravity_m_s2)
    }

    /// Gravity of the filling before t = 0 (`fill_gravity_m_s2`, else `gravity_m_s2`).
    pub fn fill_gravity(&self) -> Vec3 {
        Vec3::from(self.fill_gravity_m_s2.unwrap_or(self.gravity_m_s2))
    }

    /// The DEM step (module doc) checked by [`dem::check_time_step`] on the smallest carrier
    /// against an equal carrier and the wall: refused above `rayleigh_fraction × min(T_R, t_H)`.
    /// `coupled_dt_s`: the fluid's step divided by the substeps, when the fluid is on.
    pub fn time_step(&self, coupled_dt_s: Option<f64>) -> Result<DemTimeStep, dem::DemError> {
        let materials = self.material_table().map_err(|_| dem::DemError::InvalidParameter { name: "carriers materials", value: f64::NAN })?;
        let r_min = 0.5 * self.diameter_min_um * 1e-6;
        let mut smallest = dem::ParticleSet::new();
        smallest.add_sphere(dem::SphereSpec::at_rest(Vec3::zeros(), r_min, self.density_kg_m3, CARRIER_MATERIAL));
        let mut wall = dem::WallSet::new();
        wall.push(dem::WallShape::plane(Vec3::zeros(), Vec3::z()), WALL_MATERIAL);
        let (dt_s, source) = match (self.dt_s, coupled_dt_s) {
            (Some(dt), _) => (dt, "dt_s"),
            (None, Some(dt)) => (dt, "fluid.dt_max_s / substeps"),
            (None, None) => {
                // The same evaluation as the check below, so the default step sits exactly on
                // the limit instead of an ulp above it.
                let probe = dem::DemParams::new(f64::INFINITY, self.gravity(), self.contact_model(), materials.clone());
                let (t_r, t_h) = match dem::check_time_step(&smallest, &wall, &probe, self.max_impact_speed_m_s, self.rayleigh_fraction) {
                    Err(dem::DemError::TimeStepTooLarge { rayleigh_time_s, hertz_time_s, .. }) => (rayleigh_time_s, hertz_time_s),
                    Err(e) => return Err(e),
                    Ok(est) => (est.rayleigh_time_s, est.hertz_time_s),
                };
                (self.rayleigh_fraction * t_r.min(t_h), "rayleigh_fraction")
            }
        };
        let params = dem::DemParams::new(dt_s, self.gravity(), self.contact_model(), materials);
        let est = dem::check_time_step(&smallest, &wall, &params, self.max_impact_speed_m_s, self.rayleigh_fraction)?;
        Ok(DemTimeStep { dt_s, rayleigh_time_s: est.rayleigh_time_s, hertz_time_s: est.hertz_time_s, source })
    }

    /// The kernels' parameters at step `dt_s`.
    pub fn dem_params(&self, dt_s: f64) -> Result<dem::DemParams, dem::MaterialError> {
        let mut params = dem::DemParams::new(dt_s, self.gravity(), self.contact_model(), self.material_table()?);
        params.max_speed_m_s = self.abort_speed_m_s;
        Ok(params)
    }
}

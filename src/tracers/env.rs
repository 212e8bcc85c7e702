//! The tracers' environment: the flow they see and the domain they move in.

use crate::Vec3;
use crate::dem::WallSdf;
use crate::fluid::{FluidDomain, FluidState, TurbulenceState};
use crate::geometry::{Device, PatchId, PatchKind};
use crate::sim::fluid_probes::velocity_at;

use super::set::LossReason;

/// The mean flow and its turbulence at a point.
pub trait FlowField: Sync {
    /// Mean fluid velocity, m/s.
    fn velocity(&self, x: &Vec3) -> Vec3;
    /// Turbulent kinetic energy (m^2/s^2) and specific dissipation (1/s); `(0, 0)` where laminar.
    fn k_omega(&self, x: &Vec3) -> (f64, f64);
}

/// Where a point lies with respect to the open boundaries of the domain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Exit {
    /// In the domain; `clearance_m` is a lower bound on the distance to its boundary.
    Inside { clearance_m: f64 },
    /// Left through an outlet patch.
    Outlet { patch: PatchId },
    /// Left any other way.
    Lost { patch: Option<PatchId>, reason: LossReason },
}

/// The walls and open boundaries the tracers move in.
pub trait TracerDomain: Sync {
    /// Signed distance to the nearest wall (positive in the fluid; a 1-Lipschitz lower bound) and
    /// the unit normal into the fluid (needed only where the distance is below a tracer radius).
    fn wall(&self, x: &Vec3) -> (f64, Vec3);
    /// Whether `x` is still in the domain, and if not, how it left.
    fn exit(&self, x: &Vec3) -> Exit;
}

/// The flow on the MAC grid: velocity trilinear from the faces
/// ([`velocity_at`]); `k`, `omega` the values of the containing cell (clamped to the grid), or
/// laminar (no dispersion) without a turbulence state.
#[derive(Clone, Copy)]
pub struct GridFlow<'a> {
    pub domain: &'a FluidDomain,
    pub state: &'a FluidState,
    pub turbulence: Option<&'a TurbulenceState>,
}

impl FlowField for GridFlow<'_> {
    fn velocity(&self, x: &Vec3) -> Vec3 {
        velocity_at(self.domain, self.state, x)
    }

    fn k_omega(&self, x: &Vec3) -> (f64, f64) {
        let Some(t) = self.turbulence else { return (0.0, 0.0) };
        let d = self.domain;
        let mut c = [0usize; 3];
        for a in 0..3 {
            let s = ((x[a] - d.origin_m[a]) / d.cell_size_m).floor();
            // NaN casts to 0: harmless, a non-finite tracer is removed after the sub-step.
            c[a] = s.clamp(0.0, (d.n_cells[a] - 1) as f64) as usize;
        }
        let i = d.cell_index(c[0], c[1], c[2]);
        (t.k_cell_m2_s2[i], t.omega_cell_per_s[i])
    }
}

/// The device as the tracers' domain: walls from a wall SDF (e.g.
/// [`DeviceWalls`](crate::sim::DeviceWalls)), open boundaries from [`Device::fluid`] (negative
/// inside; the patch label of the nearest surface where positive), as the carriers'
/// [`OutletMonitor`](crate::observe::OutletMonitor).
pub struct DeviceDomain<'a, W: WallSdf + ?Sized> {
    device: &'a Device,
    walls: &'a W,
    kinds: Vec<PatchKind>,
}

impl<'a, W: WallSdf + ?Sized> DeviceDomain<'a, W> {
    pub fn new(device: &'a Device, walls: &'a W) -> Self {
        Self { device, walls, kinds: device.patches.iter().map(|p| p.kind).collect() }
    }
}

impl<W: WallSdf + ?Sized> TracerDomain for DeviceDomain<'_, W> {
    fn wall(&self, x: &Vec3) -> (f64, Vec3) {
        self.walls.distance_and_normal(x)
    }

    fn exit(&self, x: &Vec3) -> Exit {
        let s = self.device.fluid(x);
        if s.distance_m <= 0.0 {
            return Exit::Inside { clearance_m: -s.distance_m };
        }
        if !s.distance_m.is_finite() {
            return Exit::Lost { patch: None, reason: LossReason::NonFinite };
        }
        match self.kinds.get(s.patch as usize) {
            Some(PatchKind::Outlet) => Exit::Outlet { patch: s.patch },
            Some(PatchKind::Inlet) => Exit::Lost { patch: Some(s.patch), reason: LossReason::Inlet },
            Some(PatchKind::Wall) => Exit::Lost { patch: Some(s.patch), reason: LossReason::Wall },
            None => Exit::Lost { patch: Some(s.patch), reason: LossReason::Unknown },
        }
    }
}

//! THE step (DESIGN.md §3): the scheduled stages in order, each timed; see `Simulation::step`.

use super::*;

impl Simulation {
    /// Advances the clock by `dt_s` (one output interval): THE step of every scene, the
    /// schedule's stages in order, each timed (`StageTimers`):
    ///
    /// ```text
    ///   drive: the live input covering t + dt_s
    ///   with a fluid, fluid steps (adaptive, evened onto t + dt_s), each followed by
    ///       drive (dose protector at the step's end) -> coupling to particles
    ///       -> DEM sub-steps to the fluid's time (held while the protector is closed)
    ///       -> coupling to fluid -> tracers
    ///   without one, DEM sub-steps to t + dt_s
    ///   drive (the boundary value at t + dt_s) -> observe
    /// ```
    ///
    /// A stage the scene does not need is absent and costs nothing: the fluid-only, DEM-only and
    /// drive-only scenes are this loop with stages missing.
    pub fn step(&mut self, dt_s: f64) -> Result<(), SimError> {
        let t_next = self.clock.time_s + dt_s;
        self.cover_input(t_next)?;
        let before = self.state;
        if self.fluid.is_some() {
            self.fluid_steps_to(t_next)?;
        } else if let Some(dem) = self.dem.as_mut() {
            let started = std::time::Instant::now();
            let result = dem.advance_to(t_next);
            self.timers.add(Stage::Dem, started.elapsed().as_secs_f64());
            result?;
        } else if self.schedule.stages.contains(&Stage::Dem) {
            return Err(SimError::Dem("the DEM stage ran before its bed was built".into()));
        }
        self.clock.time_s = t_next;
        self.clock.step += 1;
        let started = std::time::Instant::now();
        self.drive_stage();
        self.timers.add(Stage::Drive, started.elapsed().as_secs_f64());
        let started = std::time::Instant::now();
        self.measure_fluid();
        self.observe_stage(dt_s, before);
        self.timers.add(Stage::Observe, started.elapsed().as_secs_f64());
        Ok(())
    }

    /// The fluid steps of one output interval, each with the stages that follow it.
    fn fluid_steps_to(&mut self, t_next: f64) -> Result<(), SimError> {
        let four_way = self.schedule.stages.contains(&Stage::CouplingToFluid);
        let Self { fluid, dem, tracers, coupling, carrier_obs, drive, timers, device, .. } = self;
        let Some(fluid) = fluid.as_mut() else { return Err(SimError::Fluid("the fluid stage ran without a fluid scene".into())) };
        fluid.begin_interval(t_next, drive);
        while fluid.needs_step_to(t_next) {
            let started = std::time::Instant::now();
            let stepped = fluid.step_towards(t_next, drive);
            timers.add(Stage::Fluid, started.elapsed().as_secs_f64());
            let stepped_dt = stepped?.dt_s;
            let t = fluid.state.time_s;
            let started = std::time::Instant::now();
            let open = Self::protector_at(&self.case.dose_protector, drive, &mut self.state, t);
            timers.add(Stage::Drive, started.elapsed().as_secs_f64());
            if let (Some(exchange), Some(dem)) = (coupling.as_mut(), dem.as_mut()) {
                let started = std::time::Instant::now();
                let result = exchange.to_particles(&fluid.solver, &fluid.state, fluid.params(), &mut dem.state.particles);
                timers.add(Stage::CouplingToParticles, started.elapsed().as_secs_f64());
                result.map_err(|e| SimError::Coupling(format!("{e} at t = {t:.6e} s")))?;
                let started = std::time::Instant::now();
                carrier_obs.record_step(exchange, fluid, &dem.state.particles);
                timers.add(Stage::Observe, started.elapsed().as_secs_f64());
            }
            if let Some(dem) = dem.as_mut() {
                let started = std::time::Instant::now();
                let result = if open { dem.advance_to(t) } else { Ok(dem.hold_to(t)) };
                timers.add(Stage::Dem, started.elapsed().as_secs_f64());
                result?;
            }
            if let (Some(exchange), true) = (coupling.as_mut(), four_way) {
                let started = std::time::Instant::now();
                let result = exchange.to_fluid(&mut fluid.solver, &fluid.state);
                timers.add(Stage::CouplingToFluid, started.elapsed().as_secs_f64());
                result.map_err(|e| SimError::Coupling(format!("{e} at t = {t:.6e} s")))?;
            }
            if let (Some(tracers), Some(device), true) = (tracers.as_mut(), device.as_ref(), open) {
                let started = std::time::Instant::now();
                let released_at = self.state.dose_protector_opened_s.unwrap_or(t);
                let result = tracers.release(released_at, device, dem.as_ref(), self.case.case.seed).and_then(|()| tracers.step(fluid, device, stepped_dt));
                timers.add(Stage::Tracers, started.elapsed().as_secs_f64());
                result?;
            }
        }
        fluid.end_interval(t_next);
        Ok(())
    }

    /// A live drive: waits (live pacing) until the input covers `t_s`, taking what arrived
    /// (`io::live`); `Stopped` when the source timed out with `on_timeout = "stop"` or a control
    /// stop came while waiting. Booked under the drive stage. Nothing for other drives.
    pub(super) fn cover_input(&mut self, t_s: f64) -> Result<(), SimError> {
        let (Some(live), Some(trace)) = (self.live.as_mut(), self.drive.live_trace_mut()) else { return Ok(()) };
        let started = std::time::Instant::now();
        let control = &self.control;
        let coverage = live.cover(t_s, trace, &|| control.stop_requested());
        self.pending_events.extend(live.take_events());
        self.timers.add(Stage::Drive, started.elapsed().as_secs_f64());
        match coverage {
            crate::io::live::Coverage::Ready => Ok(()),
            crate::io::live::Coverage::Stop => Err(SimError::Stopped("input_timeout")),
            crate::io::live::Coverage::Interrupted => Err(SimError::Stopped("control_stop")),
        }
    }

    /// Stage 1: the boundary value at t and the dose-protector state.
    pub(super) fn drive_stage(&mut self) {
        let t = self.clock.time_s;
        self.state.pressure_drop_pa = self.drive.pressure_drop_pa(t);
        self.state.flow_rate_m3_s = self.drive.flow_rate_m3_s(t);
        Self::protector_at(&self.case.dose_protector, &self.drive, &mut self.state, t);
    }

    /// Whether the powder is exposed at `t`: the dose protector opens when the drive's pressure
    /// drop reaches its trigger (without a protector, at t = 0). The opening instant is found
    /// exactly (bisection on the profile), not at step resolution.
    fn protector_at(protector: &crate::case::DoseProtectorConfig, drive: &crate::profile::Drive, state: &mut DriveState, t: f64) -> bool {
        if state.dose_protector_opened_s.is_none() {
            if !protector.enabled {
                state.dose_protector_opened_s = Some(0.0);
            } else if drive.pressure_drop_pa(t) >= protector.trigger_pressure_drop_pa {
                state.dose_protector_opened_s = drive.trigger_time_s(protector.trigger_pressure_drop_pa, t);
            }
        }
        state.dose_protector_opened_s.is_some()
    }

    /// With a fluid, the pressure drop and flow rate are the fluid's measured values (the paper's
    /// measurement: area-averaged inlet minus outlet pressure, outlet flux), not the lumped model's.
    pub(super) fn measure_fluid(&mut self) {
        if let Some(fluid) = self.fluid.as_mut() {
            let o = fluid.observe();
            self.state.pressure_drop_pa = o.pressure_drop_pa;
            self.state.flow_rate_m3_s = o.flow_rate_m3_s;
        }
    }

    /// Stage 7: integrals and extremes of the drive.
    pub(super) fn observe_stage(&mut self, dt_s: f64, before: DriveState) {
        let o = &mut self.observed;
        o.inhaled_volume_m3 += 0.5 * dt_s * (before.flow_rate_m3_s + self.state.flow_rate_m3_s);
        o.peak_pressure_drop_pa = o.peak_pressure_drop_pa.max(self.state.pressure_drop_pa);
        o.peak_flow_rate_m3_s = o.peak_flow_rate_m3_s.max(self.state.flow_rate_m3_s);
    }
}

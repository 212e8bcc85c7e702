//! The output loop of a run: rows, probes, sections, frames, checkpoints, stop and summary.

use std::sync::atomic::Ordering;

use super::*;

impl Simulation {
    /// Reports the row just written to the `on_row` receiver.
    fn report_row(&mut self, last_row: u64) {
        let p = RowProgress {
            time_s: self.clock.time_s,
            end_time_s: self.case.case.end_time_s,
            row: self.series_rows.saturating_sub(1),
            last_row,
            fluid_steps: self.fluid.as_ref().map_or(0, |f| f.steps),
            pressure_drop_pa: self.state.pressure_drop_pa,
            flow_rate_m3_s: self.state.flow_rate_m3_s,
        };
        if let Some(f) = self.on_row.as_mut() {
            f(&p);
        }
    }

    /// Takes up the checkpoint in `out` (`sim::checkpoint`): `run` then continues from its time,
    /// keeping series.csv and probes.csv up to it. Refused, before anything is written, for a
    /// checkpoint of another case or grid, a damaged file, or a case that records run.rrd or
    /// run.mcap (the recording would start again empty). After an error the simulation may hold
    /// part of the checkpoint: discard it.
    pub fn resume(&mut self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        let path = out.file(checkpoint::FILE);
        let o = &self.case.output;
        for (on, key) in [(o.rerun.enabled, "output.rerun.enabled"), (o.mcap.enabled, "output.mcap.enabled")] {
            if on {
                return Err(SimError::Checkpoint(format!("{key} = true: a resumed run would start its recording again empty; resume with it off")));
            }
        }
        let c = checkpoint::Checkpoint::read(&path)?;
        c.check_case(&self.case, &path)?;
        let in_file = |e: SimError| match e {
            SimError::Checkpoint(m) => SimError::Checkpoint(format!("{}: {m}", path.display())),
            other => other,
        };
        match (self.fluid.as_mut(), c.fluid) {
            (Some(fluid), Some(f)) => fluid.restore(f).map_err(in_file)?,
            (None, None) => {}
            _ => return Err(in_file(SimError::Checkpoint("its scene (with or without a fluid) is not this case's".into()))),
        }
        self.clock = c.clock;
        self.state = c.drive;
        self.observed = c.observed;
        self.timers = c.timers;
        self.series_rows = c.series_rows;
        self.resumed_from_s = Some(c.clock.time_s);
        Ok(())
    }

    /// Writes `checkpoint.bin` of the current state (after its output row).
    fn write_checkpoint(&mut self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        let started = std::time::Instant::now();
        let c = checkpoint::Checkpoint {
            dpisim_version: env!("CARGO_PKG_VERSION").to_string(),
            case_json: checkpoint::comparable_case(&self.case).to_string(),
            clock: self.clock,
            drive: self.state,
            observed: self.observed,
            timers: self.timers.clone(),
            series_rows: self.series_rows,
            fluid: self.fluid.as_ref().map(FluidScene::checkpoint),
        };
        c.write(&out.file(checkpoint::FILE))?;
        self.checkpoints_written += 1;
        self.last_checkpoint_s = Some(self.clock.time_s);
        self.checkpoint_wall_time_s += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// Output rows between checkpoints; 0 when they are off.
    fn checkpoint_rows(&self) -> u64 {
        let every = self.case.output.checkpoint_interval_s;
        if every > 0.0 { ((every / self.case.output.interval_s).round() as u64).max(1) } else { 0 }
    }

    /// The numbers a control status reply carries.
    fn status_snapshot(&self) -> crate::io::live::StatusSnapshot {
        crate::io::live::StatusSnapshot {
            sim_time_s: self.clock.time_s,
            step: self.clock.step,
            end_time_s: self.case.case.end_time_s,
            input: self.live.as_ref().map(|l| (l.lag().lag_s, l.lag().wall_lag_s, l.stats().accepted, l.stats().rejected_total())),
        }
    }

    /// Runs to `case.end_time_s` (a coupled scene may stop before: `scene_done`), one
    /// [`Simulation::step`] per output interval, writing series.csv as it goes and summary.json
    /// and the run plots at the end. A DEM scene first builds
    /// its bed (`bed.csv`, `bed.png`). On a failure the rows written so far stay, and summary.json
    /// is written with `status = "failed"` and the error, before the error is returned.
    pub fn run(&mut self, out: &crate::io::OutputDir) -> Result<crate::io::Summary, SimError> {
        let wall = std::time::Instant::now();
        // Sinks and links first: one this build lacks is refused before anything is written.
        // One zenoh session serves the sink, the live input and the control queryable.
        let mut link = crate::io::live::RunLink::open(&self.case)?;
        let mut sinks = crate::io::sinks::SinkSet::from_case(&self.case, &self.base_dir, out, &link)?;
        self.control = link.control()?;
        self.live = link.live_input(&self.case)?;
        let mut stepped = self.run_steps(out, wall, &mut sinks);
        if let Err(SimError::Stopped(reason)) = stepped {
            self.stopped = Some(reason);
            self.publish_stop(&mut sinks, wall, reason);
            stepped = self.write_end_state(out);
            if stepped.is_ok() && self.checkpoint_rows() > 0 {
                stepped = self.write_checkpoint(out);
            }
        }
        // The probes' last rows and spectra: also of a stopped or failed run.
        if let Some(fluid) = self.fluid.as_mut() {
            let probes = fluid.probes.finish(out).map_err(SimError::from);
            stepped = stepped.and(probes);
        }
        // The run plots (plot_*.png) of the rows written: also of a stopped or failed run. A plot
        // that cannot be drawn is reported in summary.json, not as the run's failure.
        let plots = if self.dem.is_some() || self.fluid.is_some() {
            let title = &self.case.case.name;
            crate::io::run_plots::write_run_plots(&out.file("series.csv"), &out.path, title, self.state.dose_protector_opened_s)
                .map_err(|e| e.to_string())
        } else {
            Ok(Vec::new())
        };
        self.control.finish(self.status_snapshot());
        // Finished also on error: the workers flush and join, and what was sent stays sent.
        let stream_stats = sinks.finish();
        link.close();
        let mut summary = crate::io::Summary::new(&self.case.case.name);
        match (&stepped, self.stopped) {
            (Ok(()), None) => {
                summary.set("status", "completed");
                summary.set("end_reason", self.end_reason);
            }
            (Ok(()), Some(reason)) => {
                summary.set("status", "stopped");
                summary.set("stop_reason", reason);
            }
            (Err(e), _) => {
                summary.set("status", "failed");
                summary.set("error", e.to_string());
            }
        }
        self.fill_summary(&mut summary, wall, &stream_stats);
        match plots {
            Ok(files) => summary.set("plots", files.iter().filter_map(|f| f.file_name()).map(|f| f.to_string_lossy().into_owned()).collect::<Vec<_>>()),
            Err(e) => summary.set("plots_error", e),
        }
        summary.write(&out.file("summary.json"))?;
        stepped.map(|()| summary)
    }

    /// The scalar results so far (also of a failed run).
    fn fill_summary(&self, summary: &mut crate::io::Summary, wall: std::time::Instant, stream_stats: &[crate::io::sinks::SinkStats]) {
        summary.set("device_model", "lumped: dp = (R Q)^2 + I dQ/dt");
        summary.set("final_pressure_drop_pa", self.state.pressure_drop_pa);
        summary.set("final_flow_rate_lpm", crate::profile::m3_s_to_lpm(self.state.flow_rate_m3_s));
        summary.set("peak_pressure_drop_pa", self.observed.peak_pressure_drop_pa);
        summary.set("peak_flow_rate_lpm", crate::profile::m3_s_to_lpm(self.observed.peak_flow_rate_m3_s));
        summary.set("inhaled_volume_l", crate::profile::m3_to_l(self.observed.inhaled_volume_m3));
        summary.set("dose_protector_time_s", self.state.dose_protector_opened_s.map_or(serde_json::Value::Null, Into::into));
        for (stage, seconds) in self.timers.totals() {
            summary.set(&format!("stage_{}_wall_time_s", stage.name()), *seconds);
        }
        let stream_total = |f: fn(&crate::io::sinks::SinkStats) -> u64| stream_stats.iter().map(f).sum::<u64>();
        summary.set("stream_frames_sent", stream_total(|s| s.frames_sent));
        summary.set("stream_frames_dropped", stream_total(|s| s.frames_dropped));
        for s in stream_stats {
            summary.set(&format!("stream_{}_frames_sent", s.name), s.frames_sent);
            summary.set(&format!("stream_{}_frames_dropped", s.name), s.frames_dropped);
            summary.set(&format!("stream_{}_write_errors", s.name), s.write_errors);
            summary.set(&format!("stream_{}_particle_frames_sent", s.name), s.particle_frames_sent);
            if let Some(e) = &s.first_error {
                summary.set(&format!("stream_{}_first_error", s.name), e.as_str());
            }
        }
        if let Some(live) = &self.live {
            live.summarise(summary);
        }
        let or_null = |t: Option<f64>| t.map_or(serde_json::Value::Null, Into::into);
        summary.set("resumed_from_time_s", or_null(self.resumed_from_s));
        summary.set("checkpoints_written", self.checkpoints_written);
        summary.set("checkpoint_time_s", or_null(self.last_checkpoint_s));
        summary.set("checkpoint_wall_time_s", self.checkpoint_wall_time_s);
        let mut steps = vec![("drive", self.clock.step)];
        if let Some(dem) = &self.dem {
            dem_summary(dem, summary);
            steps.push(("dem", dem.run_steps));
        }
        if let Some(fluid) = &self.fluid {
            fluid.fill_summary(summary);
            steps.push(("fluid", fluid.steps));
        }
        if let Some(tracers) = &self.tracers {
            tracers.fill_summary(summary);
        }
        summary.finish(self.clock.time_s, wall.elapsed().as_secs_f64(), &steps);
    }

    /// The steps of `run`: a DEM scene's bed first (`bed.csv`, `bed.png`), then a series.csv row
    /// and a frame for the sinks per output interval, and a DEM scene's end state
    /// (`particles.csv`).
    fn run_steps(
        &mut self,
        out: &crate::io::OutputDir,
        wall: std::time::Instant,
        sinks: &mut crate::io::sinks::SinkSet,
    ) -> Result<(), SimError> {
        if self.schedule.stages.contains(&Stage::Dem) && self.dem.is_none() {
            let device = self.device.clone().ok_or_else(|| SimError::Dem("the DEM stage has no device".into()))?;
            let scene = DemScene::new(&self.case, device, &self.base_dir, &out.file("bed.csv"))?;
            let title = format!("{}: bed of {} carriers at t = 0", self.case.case.name, scene.state.particles.len());
            crate::io::bed::write_bed_png(&out.file("bed.png"), &title, &scene.bed(), &scene.views())
                .map_err(|e| SimError::Dem(e.to_string()))?;
            self.dem = Some(scene);
        }
        let columns = self.series_columns();
        let path = out.file("series.csv");
        // Resumed: the rows up to the checkpoint's time are kept, the next one is row k.
        let resumed = self.resumed_from_s.is_some();
        let mut series = if resumed {
            crate::io::SeriesWriter::resume(&path, &columns, self.series_rows as usize)?
        } else {
            crate::io::SeriesWriter::create(&path, &columns)?
        };
        // A live drive needs its input at t = 0 before the first row.
        if self.live.is_some() && !resumed {
            self.cover_input(0.0)?;
            self.drive_stage();
            self.observe_stage(0.0, self.state);
        }
        if let Some(fluid) = &self.fluid {
            fluid.check_finite()?;
        }
        if !resumed {
            series.write_row(&self.series_row())?;
            self.series_rows = 1;
        }
        let mut protector_announced = false;
        self.publish(sinks, wall, &mut protector_announced, false, Vec::new());
        let interval = self.case.output.interval_s;
        let n = (self.case.case.end_time_s / interval).round().max(1.0) as u64;
        self.report_row(n);
        let checkpoint_rows = self.checkpoint_rows();
        for k in self.series_rows..=n {
            if self.control.between_steps(self.status_snapshot()) == crate::io::live::Flow::Stop {
                return Err(SimError::Stopped("control_stop"));
            }
            if STOP_REQUESTED.load(Ordering::SeqCst) {
                return Err(SimError::Stopped("signal"));
            }
            let t_next = (k as f64 * interval).min(self.case.case.end_time_s);
            self.step(t_next - self.clock.time_s)?;
            let row = self.series_row();
            series.write_row(&row)?;
            self.series_rows += 1;
            self.report_row(n);
            if let Some(fluid) = self.fluid.as_mut() {
                fluid.probes.flush(out)?;
            }
            // A steady fluid stops at convergence (its last row is the converged state); a scene
            // with particles once it no longer needs stepping.
            if self.fluid.as_ref().is_some_and(FluidScene::converged) {
                self.end_reason = "steady_converged";
            } else if let Some(reason) = self.scene_done() {
                self.end_reason = reason;
            }
            let last = k == n || self.end_reason != "end_time";
            let sections = match self.fluid.as_mut() {
                Some(fluid) => fluid.write_sections_if_due(&out.path, last)?,
                None => Vec::new(),
            };
            self.publish(sinks, wall, &mut protector_announced, last, sections);
            if checkpoint_rows > 0 && (last || k % checkpoint_rows == 0) {
                self.write_checkpoint(out)?;
            }
            if last {
                break;
            }
        }
        if let Some(fluid) = &self.fluid {
            fluid.check_steady()?;
        }
        self.write_end_state(out)
    }

    /// Whether a scene of the air and its particles (carriers, fines or both) no longer needs stepping
    /// (`case.stop_when_done`; a DEM-only scene runs to its end time): every carrier and fine
    /// has left the device ("dose_emitted"), or none has left for `case.trapped_after_s`, counted
    /// from the later of the powder's exposure and the last departure ("trapped": the ones left
    /// rest in a corner or orbit without leaving, as the paper's carriers trapped at the step
    /// edge). Checked at each output row.
    fn scene_done(&self) -> Option<&'static str> {
        let c = &self.case.case;
        self.fluid.as_ref()?;
        let (dem, fines) = (self.dem.as_ref(), self.tracers.as_ref());
        if dem.is_none() && fines.is_none() {
            return None;
        }
        let opened = self.state.dose_protector_opened_s?;
        if !c.stop_when_done {
            return None;
        }
        if fines.is_some_and(|f| f.released_at_s.is_none()) {
            return None;
        }
        if dem.is_none_or(|d| d.state.particles.is_empty()) && fines.is_none_or(|f| f.set.is_empty()) {
            return Some("dose_emitted");
        }
        let carrier_left = dem.and_then(|d| d.outlet.crossings.last().map(|x| x.time_s));
        let fines_left = fines.into_iter().flat_map(|f| f.set.departed.iter().filter_map(|d| d.fate.time_s()));
        let since = carrier_left.into_iter().chain(fines_left).fold(opened, f64::max);
        (self.clock.time_s - since >= c.trapped_after_s).then_some("trapped")
    }

    /// The outputs of the end state: a DEM scene's `particles.csv` and `crossings.csv`.
    fn write_end_state(&self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        if let Some(dem) = &self.dem {
            crate::io::bed::write_bed_csv(&out.file("particles.csv"), &dem.bed()).map_err(|e| SimError::Dem(e.to_string()))?;
            crate::observe::write_crossings_csv(&out.file("crossings.csv"), &dem.outlet).map_err(SimError::Dem)?;
            if self.coupling.is_some() {
                self.carrier_obs.profile.write_csv(&out.file("carrier_speed_profile.csv")).map_err(SimError::Dem)?;
            }
        }
        Ok(())
    }

    /// A run that stopped early: the pending events, `run_stopped` and `run_finished`, in a last
    /// frame of the last time computed (no scalars: those went out with its row).
    fn publish_stop(&mut self, sinks: &mut crate::io::sinks::SinkSet, wall: std::time::Instant, reason: &'static str) {
        use crate::io::sinks::{Event, Frame};
        let mut frame = Frame::new(self.clock.time_s, self.clock.step, wall.elapsed().as_secs_f64());
        frame.events = std::mem::take(&mut self.pending_events);
        frame.events.push(Event::RunStopped { time_s: self.clock.time_s, step: self.clock.step, reason });
        frame.events.push(Event::RunFinished { time_s: self.clock.time_s, step: self.clock.step });
        if !sinks.is_empty() {
            sinks.offer(frame);
        }
    }

    /// Stage 8: the frame of the current state handed to the sinks (never waits on a network).
    fn publish(
        &mut self,
        sinks: &mut crate::io::sinks::SinkSet,
        wall: std::time::Instant,
        protector_announced: &mut bool,
        last: bool,
        section_images: Vec<std::path::PathBuf>,
    ) {
        use crate::io::sinks::{Event, Frame, InputLag, Quantity};
        let drive_events = std::mem::take(&mut self.pending_events);
        if sinks.is_empty() {
            return;
        }
        let started = std::time::Instant::now();
        let mut frame = Frame::new(self.clock.time_s, self.clock.step, wall.elapsed().as_secs_f64())
            .with_scalar(Quantity::PressureDrop, self.state.pressure_drop_pa)
            .with_scalar(Quantity::FlowRate, self.state.flow_rate_m3_s)
            .with_scalar(Quantity::InhaledVolume, self.observed.inhaled_volume_m3);
        let particles_due = sinks.wants_particles(self.clock.time_s);
        if let Some(dem) = &self.dem {
            frame = frame
                .with_scalar(Quantity::OutletMassFlow, dem.outlet.last_interval.mass_flow_kg_s)
                .with_scalar(Quantity::EmittedMass, dem.outlet.totals.emitted_mass_kg);
            if particles_due {
                frame.particles = Some(std::sync::Arc::new(crate::io::sinks::ParticleStates::from_set(&dem.state.particles)));
            }
        }
        if let Some(fines) = self.tracers.as_ref().filter(|_| particles_due) {
            frame.fines = Some(std::sync::Arc::new(crate::io::sinks::ParticleStates::from_tracers(&fines.set, fines.diameter_m())));
        }
        if let (Some(time_s), false) = (self.state.dose_protector_opened_s, *protector_announced) {
            frame.events.push(Event::DoseProtectorOpened { time_s });
            *protector_announced = true;
        }
        frame.events.extend(drive_events);
        frame.input = self.live.as_ref().map(|l| InputLag { lag_s: l.lag().lag_s, wall_lag_s: l.lag().wall_lag_s });
        frame.section_images = section_images;
        if last {
            frame.events.push(Event::RunFinished { time_s: self.clock.time_s, step: self.clock.step });
        }
        sinks.offer(frame);
        self.timers.add(Stage::Publish, started.elapsed().as_secs_f64());
    }
}


/// Finite numbers as JSON numbers, anything else as null (summary.json never holds NaN).
fn number(v: f64) -> serde_json::Value {
    if v.is_finite() { v.into() } else { serde_json::Value::Null }
}

/// The DEM keys of summary.json: the bed report of the bed handed to the run, the setup (insertion,
/// settling), the time-step limits and the run's throughput.
fn dem_summary(dem: &DemScene, s: &mut crate::io::Summary) {
    let b = &dem.setup.bed;
    let ts = &dem.setup.time_step;
    s.set("bed_particles", b.particles as u64);
    s.set("bed_mass_mg", b.mass_kg * 1e6);
    s.set("bed_height_mm", b.fill_height_m * 1e3);
    s.set("bed_solid_fraction", number(b.solid_fraction_below_fill_height));
    s.set("bed_solid_fraction_core", b.solid_fraction_core.map_or(serde_json::Value::Null, number));
    s.set("bed_max_overlap_over_diameter", b.max_overlap_over_diameter);
    s.set("bed_coordination_number", b.coordination_number);
    s.set("dem_inserted_particles", dem.setup.inserted as u64);
    s.set("dem_insertion_wall_time_s", dem.setup.insertion_wall_time_s);
    s.set("dem_dt_s", ts.dt_s);
    s.set("dem_dt_source", ts.source);
    s.set("dem_rayleigh_time_s", ts.rayleigh_time_s);
    s.set("dem_hertz_time_s", ts.hertz_time_s);
    s.set("dem_wall_sdf", if dem.setup.wall_sample_spacing_m.is_some() { "sampled" } else { "exact" });
    s.set("dem_wall_sample_spacing_um", dem.setup.wall_sample_spacing_m.map_or(serde_json::Value::Null, |h| ((h * 1e12).round() / 1e6).into()));
    s.set("dem_wall_setup_wall_time_s", dem.setup.wall_setup_wall_time_s);
    match &dem.setup.settle {
        Some(r) => {
            let n = b.particles.max(1) as f64;
            s.set("settle_time_s", r.steps as f64 * ts.dt_s);
            s.set("settle_steps", r.steps);
            // Translational, as the criterion (dem::settle).
            s.set("settle_kinetic_energy_j", r.kinetic_energy_j);
            s.set("settle_threshold_j", r.threshold_j);
            s.set("settle_wall_time_s", dem.setup.settle_wall_time_s);
            let rate = if dem.setup.settle_wall_time_s > 0.0 { r.steps as f64 * n / dem.setup.settle_wall_time_s } else { 0.0 };
            s.set("settle_particle_steps_per_second", rate);
        }
        None => {
            for k in ["settle_time_s", "settle_steps", "settle_kinetic_energy_j", "settle_threshold_j"] {
                s.set(k, serde_json::Value::Null);
            }
        }
    }
    s.set("final_kinetic_energy_j", dem.state.particles.kinetic_energy());
    s.set("final_particles", dem.state.particles.len() as u64);
    crate::observe::summarise_outlet(&dem.outlet, b.mass_kg, s);
    s.set("dem_run_wall_time_s", dem.run_wall_time_s);
    let rate = if dem.run_wall_time_s > 0.0 { dem.run_particle_steps as f64 / dem.run_wall_time_s } else { 0.0 };
    s.set("dem_run_particle_steps_per_second", rate);
}

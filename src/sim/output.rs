//! Files a run leaves in its output directory: trace.csv, summary.json, plots.

use std::io::Write;
use std::path::Path;

use super::{SimRun, TraceRow};

/// Header of trace.csv; one column per [`TraceRow`] field, units in the names.
pub const TRACE_HEADER: &str = "t_s,bsg_speed_rpm,crank_speed_rpm,bsg_speed_crank_side_rpm,speed_ref_crank_side_rpm,torque_request_nm,bsg_torque_nm,belt_torque_nm,engine_torque_nm,engine_indicated_nm,twist_rad,crank_angle_rad,torque_limit_nm,ecu_state,engine_state,bsg_stuck,saturated,bsg_friction_nm,rigid_belt_torque_nm,slip_bsg_pct,slip_crank_pct,span1_tension_n,span2_tension_n,tensioner1_deg,tensioner2_deg,vehicle_speed_kmh,target_kmh,gear,clutch,pedal_pct,soc_pct,engine_request_nm";

/// Columns of trace.csv.
pub const TRACE_COLUMNS: usize = 32;

/// Writes trace rows as CSV (belt ratio `ratio` for the crank-side BSG speed).
pub fn write_trace_csv(path: &Path, rows: &[TraceRow], ratio: f64) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{TRACE_HEADER}")?;
    for r in rows {
        write_trace_row(&mut w, r, ratio)?;
    }
    w.flush()
}

/// Writes one trace row (no header).
pub fn write_trace_row(w: &mut impl Write, r: &TraceRow, ratio: f64) -> std::io::Result<()> {
    let rpm = crate::rad_s_to_rpm;
    {
        writeln!(
            w,
            "{:.6},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.7},{:.5},{:.3},{},{},{},{},{:.4},{:.4},{:.3},{:.3},{:.2},{:.2},{:.3},{:.3},{:.3},{:.2},{},{},{:.1},{:.2},{:.2}",
            r.t_s,
            rpm(r.omega_bsg_rad_s),
            rpm(r.omega_ice_rad_s),
            rpm(r.omega_bsg_rad_s / ratio),
            rpm(r.speed_ref_rad_s / ratio),
            r.torque_request_nm,
            r.bsg_torque_nm,
            r.belt_torque_nm,
            r.engine_torque_nm,
            r.engine_indicated_nm,
            r.twist_rad,
            r.theta_crank_rad,
            r.torque_limit_nm,
            r.ecu_state,
            r.engine_state,
            u8::from(r.bsg_stuck),
            u8::from(r.saturated),
            r.bsg_friction_nm,
            r.rigid_belt_torque_nm,
            r.slip_bsg_pct,
            r.slip_crank_pct,
            r.span_tension_n[0],
            r.span_tension_n[1],
            r.tensioner_deg[0],
            r.tensioner_deg[1],
            r.vehicle_speed_kmh,
            r.target_kmh,
            r.gear,
            r.clutch,
            r.pedal_pct,
            r.soc_pct,
            r.engine_request_nm,
        )
    }
}

/// Reads trace.csv back (the bench merges the processes' traces). Rows that do not parse are
/// skipped and counted.
pub fn read_trace_csv(path: &Path, ratio: f64) -> std::io::Result<(Vec<TraceRow>, usize)> {
    let text = std::fs::read_to_string(path)?;
    let rad = crate::rpm_to_rad_s;
    let (mut rows, mut bad) = (Vec::new(), 0);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').filter_map(|x| x.parse().ok()).collect();
        if v.len() != TRACE_COLUMNS {
            bad += 1;
            continue;
        }
        rows.push(TraceRow {
            t_s: v[0],
            omega_bsg_rad_s: rad(v[1]),
            omega_ice_rad_s: rad(v[2]),
            speed_ref_rad_s: rad(v[4]) * ratio,
            torque_request_nm: v[5],
            bsg_torque_nm: v[6],
            belt_torque_nm: v[7],
            engine_torque_nm: v[8],
            engine_indicated_nm: v[9],
            twist_rad: v[10],
            theta_crank_rad: v[11],
            torque_limit_nm: v[12],
            ecu_state: v[13] as u8,
            engine_state: v[14] as u8,
            bsg_stuck: v[15] != 0.0,
            saturated: v[16] != 0.0,
            bsg_friction_nm: v[17],
            rigid_belt_torque_nm: v[18],
            slip_bsg_pct: v[19],
            slip_crank_pct: v[20],
            span_tension_n: [v[21], v[22]],
            tensioner_deg: [v[23], v[24]],
            vehicle_speed_kmh: v[25],
            target_kmh: v[26],
            gear: v[27] as u8,
            clutch: v[28] as u8,
            pedal_pct: v[29],
            soc_pct: v[30],
            engine_request_nm: v[31],
        });
    }
    Ok((rows, bad))
}

/// Writes any serialisable value as pretty JSON.
pub fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")
}

/// Writes trace.csv, summary.json and plot.svg (and slip.svg on the slip belt) of one run into
/// `dir`.
pub fn write_run(dir: &Path, run: &SimRun, ratio: f64) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    write_trace_csv(&dir.join("trace.csv"), &run.trace, ratio)?;
    write_json(&dir.join("summary.json"), &run.summary)?;
    let title = format!(
        "{}: {} tuning",
        run.summary.scenario,
        run.summary.tuning.kind.as_str()
    );
    super::plot::fig8(&dir.join("plot.svg"), &[(title.as_str(), run)], ratio)
        .map_err(std::io::Error::other)?;
    if run.summary.belt.is_some() {
        super::plot::slip(&dir.join("slip.svg"), &[(title.as_str(), run)])
            .map_err(std::io::Error::other)?;
    }
    Ok(())
}

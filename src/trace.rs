//! The traces the nodes record, in one place: the plant's rows (`trace.csv`, also written by the
//! plant process as `plant-trace.csv`), the ECU's rows (`ecu-trace.csv`), their CSV formats
//! (written and read back), and the merge of the ECU's columns into the plant's rows by time.

use std::io::Write;
use std::path::Path;

use crate::ecu::EcuState;
use crate::plant::{PlantInputs, PlantOutputs};

/// A row of either node's trace, as it leaves the real-time loop.
#[derive(Debug, Clone, Copy)]
pub enum TraceRecord {
    /// The plant's.
    Plant(TraceRow),
    /// The ECU's.
    Ecu(EcuRow),
}

/// One row of the ECU's trace.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EcuRow {
    /// ECU time.
    pub t_s: f64,
    /// Speed reference (BSG side).
    pub speed_ref_rad_s: f64,
    /// Torque requested.
    pub torque_request_nm: f64,
    /// ECU state.
    pub state: EcuState,
    /// Speed controller saturated.
    pub saturated: bool,
    /// Inverter feedback usable.
    pub feedback_valid: bool,
    /// The BSG speed the ECU read this cycle (the inverter's report, as received).
    pub bsg_speed_rad_s: f64,
    /// The identification's excitation in the request (`[ecu.identify]`; 0 without).
    pub excitation_nm: f64,
    /// The inverter mode the ECU asked for this cycle: the bench's code (0 off, 1 standby,
    /// 2 torque, 3 fault-reset; None in a file written before the column) ...
    pub mode_sent: Option<u8>,
    /// ... and the value it asks for in the DBC's mode signal (the role's map; NaN without a
    /// mode signal). Sent with the mode message's next frame.
    pub mode_sent_dbc: f64,
    /// The inverter state the ECU read: the bench's code (0 init, 1 disabled, 2 ready,
    /// 3 torque-control, 4 fault; None while the status is not usable or its code unmapped) ...
    pub inverter_state: Option<u8>,
    /// ... and the state signal's value in the last accepted status frame, as the DBC decodes
    /// it (NaN before the first).
    pub inverter_state_dbc: f64,
}

/// Header of ecu-trace.csv.
pub const ECU_TRACE_HEADER: &str =
    "t_s,speed_ref_rad_s,torque_request_nm,ecu_state,saturated,feedback_valid,bsg_speed_rad_s,excitation_nm,mode_sent,mode_sent_dbc,inverter_state,inverter_state_dbc";

/// Writes one ECU row (no header); the states by their codes, an unknown mode or inverter state
/// as −1, a value not there as `NaN`.
pub fn write_ecu_row(w: &mut impl Write, r: &EcuRow) -> std::io::Result<()> {
    writeln!(
        w,
        "{:.6},{:.4},{:.4},{},{},{},{:.5},{:.5},{},{},{},{}",
        r.t_s,
        r.speed_ref_rad_s,
        r.torque_request_nm,
        r.state.code(),
        u8::from(r.saturated),
        u8::from(r.feedback_valid),
        r.bsg_speed_rad_s,
        r.excitation_nm,
        r.mode_sent.map_or(-1, i16::from),
        r.mode_sent_dbc,
        r.inverter_state.map_or(-1, i16::from),
        r.inverter_state_dbc
    )
}

/// Reads ecu-trace.csv back; rows that do not parse are skipped and counted.
pub fn read_ecu_csv(path: &Path) -> std::io::Result<(Vec<EcuRow>, usize)> {
    let text = std::fs::read_to_string(path)?;
    let (mut rows, mut bad) = (Vec::new(), 0);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').filter_map(|x| x.parse().ok()).collect();
        let state = v
            .get(3)
            .and_then(|&c| EcuState::from_code(c as u8).filter(|_| c.fract() == 0.0));
        let code = |i: usize| {
            v.get(i)
                .filter(|c| (0.0..=255.0).contains(*c) && c.fract() == 0.0)
                .map(|&c| c as u8)
        };
        match (v.len(), state) {
            // 12 columns; 6 and 8 in files written before the speed and excitation columns and
            // before the handshake's.
            (6 | 8 | 12, Some(state)) => rows.push(EcuRow {
                t_s: v[0],
                speed_ref_rad_s: v[1],
                torque_request_nm: v[2],
                state,
                saturated: v[4] != 0.0,
                feedback_valid: v[5] != 0.0,
                bsg_speed_rad_s: v.get(6).copied().unwrap_or(f64::NAN),
                excitation_nm: v.get(7).copied().unwrap_or(0.0),
                mode_sent: code(8),
                mode_sent_dbc: v.get(9).copied().unwrap_or(f64::NAN),
                inverter_state: code(10),
                inverter_state_dbc: v.get(11).copied().unwrap_or(f64::NAN),
            }),
            _ => bad += 1,
        }
    }
    Ok((rows, bad))
}

/// Merges the ECU's columns (reference, state, saturation) into the plant's rows: each plant row
/// gets the ECU's last cycle strictly before the instant it describes (what the ECU had decided
/// by then). Both inputs in time order.
pub fn merge_ecu(rows: &mut [TraceRow], ecu: &[EcuRow]) {
    const EPS_S: f64 = 1e-9;
    let mut j = 0;
    for r in rows.iter_mut() {
        while j + 1 < ecu.len() && ecu[j + 1].t_s < r.t_s - EPS_S {
            j += 1;
        }
        if let Some(e) = ecu.get(j).filter(|e| e.t_s < r.t_s - EPS_S) {
            r.speed_ref_rad_s = e.speed_ref_rad_s;
            r.ecu_state = e.state.code();
            r.saturated = e.saturated;
        }
    }
}

/// One row of trace.csv.
#[derive(Debug, Clone, Copy, Default)]
pub struct TraceRow {
    /// Time.
    pub t_s: f64,
    /// BSG speed.
    pub omega_bsg_rad_s: f64,
    /// Crank speed.
    pub omega_ice_rad_s: f64,
    /// BSG speed reference (0 when off).
    pub speed_ref_rad_s: f64,
    /// Torque request as applied at the inverter (after the loop delay).
    pub torque_request_nm: f64,
    /// Inverter torque.
    pub bsg_torque_nm: f64,
    /// Belt torque at the crank.
    pub belt_torque_nm: f64,
    /// Engine net torque at the crank.
    pub engine_torque_nm: f64,
    /// BSG friction torque.
    pub bsg_friction_nm: f64,
    /// Belt torque a rigid belt would carry under the same torques.
    pub rigid_belt_torque_nm: f64,
    /// Mean indicated torque of the governor.
    pub engine_indicated_nm: f64,
    /// Belt twist.
    pub twist_rad: f64,
    /// Crank angle in the cycle.
    pub theta_crank_rad: f64,
    /// Inverter torque limit at the current speed.
    pub torque_limit_nm: f64,
    /// ECU state code (0 standby, 1 cranking, 2 running, 3 start-failed).
    pub ecu_state: u8,
    /// Engine state code (0 stopped, 1 cranking, 2 running).
    pub engine_state: u8,
    /// BSG friction stuck.
    pub bsg_stuck: bool,
    /// Speed controller saturated.
    pub saturated: bool,
    /// Slip at the BSG pulley (% of its surface speed).
    pub slip_bsg_pct: f64,
    /// Slip at the crank pulley.
    pub slip_crank_pct: f64,
    /// Span tensions (span 1 tight when the BSG drives).
    pub span_tension_n: [f64; 2],
    /// Tensioner arm angles (span 1, span 2).
    pub tensioner_deg: [f64; 2],
    /// Vehicle speed (0 without a car).
    pub vehicle_speed_kmh: f64,
    /// Driver's speed target.
    pub target_kmh: f64,
    /// Gear.
    pub gear: u8,
    /// Clutch code (0 open, 1 slipping, 2 locked).
    pub clutch: u8,
    /// Accelerator pedal.
    pub pedal_pct: f64,
    /// Battery state of charge.
    pub soc_pct: f64,
    /// Brake torque the engine is asked for.
    pub engine_request_nm: f64,
    /// DC-link voltage at the inverter.
    pub dc_link_v: f64,
}

impl TraceRow {
    /// A row from the plant's outputs, the inputs in force and the ECU's (reference, state,
    /// saturation); `mech` gives the rigid-belt reference torque.
    pub fn from_plant(
        po: &PlantOutputs,
        applied: &PlantInputs,
        mech: &crate::plant::belt::TwoMass,
        ctl: (f64, EcuState, bool),
    ) -> TraceRow {
        TraceRow {
            t_s: po.t_s,
            omega_bsg_rad_s: po.omega_bsg_rad_s,
            omega_ice_rad_s: po.omega_ice_rad_s,
            speed_ref_rad_s: ctl.0,
            torque_request_nm: if applied.inverter_enable {
                applied.torque_request_nm
            } else {
                0.0
            },
            bsg_torque_nm: po.bsg_torque_nm,
            belt_torque_nm: po.belt_torque_nm,
            engine_torque_nm: po.engine_torque_nm,
            bsg_friction_nm: po.bsg_friction_nm,
            rigid_belt_torque_nm: mech.rigid_belt_torque_nm(
                po.bsg_torque_nm,
                po.bsg_friction_nm,
                po.engine_torque_nm,
            ),
            engine_indicated_nm: po.engine_indicated_nm,
            twist_rad: po.twist_rad,
            theta_crank_rad: po.theta_crank_rad,
            torque_limit_nm: po.torque_limit_nm,
            ecu_state: ctl.1.code(),
            engine_state: po.engine_state.map_or(0, |e| e.code()),
            bsg_stuck: po.bsg_stuck,
            saturated: ctl.2,
            slip_bsg_pct: po.slip_bsg_pct,
            slip_crank_pct: po.slip_crank_pct,
            span_tension_n: po.span_tension_n,
            tensioner_deg: po.tensioner_deg,
            vehicle_speed_kmh: po.vehicle.map_or(0.0, |v| v.speed_kmh),
            target_kmh: po.vehicle.map_or(0.0, |v| v.target_kmh),
            gear: po.vehicle.map_or(0, |v| v.gear),
            clutch: po.vehicle.map_or(0, |v| v.clutch),
            pedal_pct: po.vehicle.map_or(0.0, |v| 100.0 * v.pedal),
            soc_pct: po.vehicle.map_or(0.0, |v| 100.0 * v.soc),
            engine_request_nm: applied.engine_torque_request_nm,
            dc_link_v: po.dc_link_v,
        }
    }
}

/// Header of trace.csv; one column per [`TraceRow`] field, units in the names.
pub const TRACE_HEADER: &str = "t_s,bsg_speed_rpm,crank_speed_rpm,bsg_speed_crank_side_rpm,speed_ref_crank_side_rpm,torque_request_nm,bsg_torque_nm,belt_torque_nm,engine_torque_nm,engine_indicated_nm,twist_rad,crank_angle_rad,torque_limit_nm,ecu_state,engine_state,bsg_stuck,saturated,bsg_friction_nm,rigid_belt_torque_nm,slip_bsg_pct,slip_crank_pct,span1_tension_n,span2_tension_n,tensioner1_deg,tensioner2_deg,vehicle_speed_kmh,target_kmh,gear,clutch,pedal_pct,soc_pct,engine_request_nm,dc_link_v";

/// Columns of trace.csv.
pub const TRACE_COLUMNS: usize = 33;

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
            "{:.6},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.7},{:.5},{:.3},{},{},{},{},{:.4},{:.4},{:.3},{:.3},{:.2},{:.2},{:.3},{:.3},{:.3},{:.2},{},{},{:.1},{:.2},{:.2},{:.3}",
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
            r.dc_link_v,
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
            dc_link_v: v[32],
        });
    }
    Ok((rows, bad))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ecu-trace.csv reads back what was written: the handshake's columns with an unknown
    /// state (−1) and values not there (NaN), and files of the older 8-column layout.
    #[test]
    fn ecu_rows_round_trip_through_the_csv() {
        let rows = [
            EcuRow {
                t_s: 0.001,
                state: EcuState::Standby,
                bsg_speed_rad_s: f64::NAN,
                mode_sent: Some(1),
                mode_sent_dbc: 2.0,
                inverter_state: None,
                inverter_state_dbc: f64::NAN,
                ..EcuRow::default()
            },
            EcuRow {
                t_s: 0.02,
                speed_ref_rad_s: 12.5,
                torque_request_nm: -3.25,
                state: EcuState::Cranking,
                saturated: true,
                feedback_valid: true,
                bsg_speed_rad_s: 100.125,
                excitation_nm: 0.5,
                mode_sent: Some(2),
                mode_sent_dbc: 5.0,
                inverter_state: Some(3),
                inverter_state_dbc: 4.0,
            },
        ];
        let dir = std::env::temp_dir().join(format!("bsg-hil-ecu-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("ecu-trace.csv");
        let mut w = Vec::new();
        writeln!(w, "{ECU_TRACE_HEADER}").unwrap();
        for r in &rows {
            write_ecu_row(&mut w, r).unwrap();
        }
        std::fs::write(&f, &w).unwrap();
        let (back, bad) = read_ecu_csv(&f).unwrap();
        assert_eq!(bad, 0);
        assert_eq!(back[1], rows[1]);
        // NaN is not equal to itself: field by field.
        assert!(back[0].bsg_speed_rad_s.is_nan() && back[0].inverter_state_dbc.is_nan());
        assert_eq!(
            (
                back[0].mode_sent,
                back[0].mode_sent_dbc,
                back[0].inverter_state
            ),
            (Some(1), 2.0, None)
        );
        assert_eq!(
            ECU_TRACE_HEADER.split(',').count(),
            String::from_utf8(w)
                .unwrap()
                .lines()
                .nth(1)
                .unwrap()
                .split(',')
                .count()
        );
        // An older file: 8 columns, the handshake unknown.
        std::fs::write(&f, "h\n0.001000,0,0,1,0,1,3.0,0.0\n").unwrap();
        let (old, bad) = read_ecu_csv(&f).unwrap();
        assert_eq!((old.len(), bad), (1, 0));
        assert!(old[0].inverter_state.is_none() && old[0].mode_sent_dbc.is_nan());
        assert!(old[0].mode_sent.is_none());
        std::fs::remove_dir_all(&dir).ok();
    }
}

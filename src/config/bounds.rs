//! The bound of every number a user can set, in one table, checked on the merged scenario
//! (file, includes, `--set`, defaults filled) before anything is built.
//!
//! A bound keeps the value physical and every solver, allocation and loop finite: an inertia of
//! 1e308 kg m² would leave the eigenvalue solver of the stability check without convergence, a
//! duration of 1e308 s would ask for an impossible trace. Each entry says why it is where it is;
//! `bsg-hil config --bounds` prints the table and config/README.md explains the judgements.
//! Relations between keys (a cycle against the substep, a stall speed below the firing speed)
//! stay in [`super::validate`].
//!
//! Keys are dotted paths as the user writes them; a pattern segment `*` matches any table key
//! (`bus.e2e.*.data_id`), `[*]` any array element and `[0]` one index
//! (`engine.full_load[*][0]`). A number without a bound is refused too: the table must cover
//! every key (a test walks every shipped scenario and every optional key).

/// One bound.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    /// Key pattern.
    pub key: &'static str,
    /// Lowest value allowed.
    pub lo: f64,
    /// Highest value allowed.
    pub hi: f64,
    /// Why.
    pub why: &'static str,
}

const fn b(key: &'static str, lo: f64, hi: f64, why: &'static str) -> Bound {
    Bound { key, lo, hi, why }
}

/// Every numeric key's bound.
pub const BOUNDS: &[Bound] = &[
    // The run. Output size (duration over trace period) is checked against a limit apart.
    b("scenario.duration_s", 1e-3, 86_400.0, "up to a day"),
    b(
        "sim.substep_hz",
        1_000.0,
        2e6,
        "the exact integrator needs ≥ 1 kHz (RK4 10 kHz, checked apart); above 2 MHz only cost",
    ),
    b("sim.trace_period_s", 1e-6, 10.0, "one row per period"),
    // BSG, belt, friction.
    b(
        "bsg.inertia_kg_m2",
        1e-5,
        1.0,
        "48 V BSG rotors are 1e-3-1e-2 kg m²",
    ),
    b("bsg.pulley_radius_m", 0.01, 0.5, "a pulley"),
    b(
        "belt.stiffness_n_m",
        100.0,
        1e8,
        "a belt, from rubber to steel; keeps the belt mode below the substep",
    ),
    b("belt.damping_n_s_m", 0.0, 1e5, "a belt's damping"),
    b("belt.slip.pretension_n", 1.0, 1e5, "a belt's pre-tension"),
    b("belt.slip.wrap_bsg_deg", 10.0, 350.0, "a wrap angle"),
    b("belt.slip.wrap_crank_deg", 10.0, 350.0, "a wrap angle"),
    b(
        "belt.slip.mu_max",
        0.05,
        5.0,
        "effective friction coefficient of a poly-V belt",
    ),
    b(
        "belt.slip.slip_at_max_pct",
        0.01,
        50.0,
        "the traction curve's peak",
    ),
    b(
        "belt.slip.large_slip_ratio",
        0.01,
        1.0,
        "a fraction of μ_max",
    ),
    b("belt.slip.large_slip_pct", 0.1, 100.0, "a slip"),
    b(
        "belt.slip.min_speed_m_s",
        1e-3,
        10.0,
        "the slip definition's floor",
    ),
    b("belt.tensioner.arms", 0.0, 2.0, "none, one or two arms"),
    b(
        "belt.tensioner.inertia_kg_m2",
        1e-6,
        1.0,
        "an arm and its idler",
    ),
    b("belt.tensioner.stiffness_nm_rad", 0.0, 1e6, "an arm spring"),
    b("belt.tensioner.damping_nms_rad", 0.0, 1e4, "an arm damper"),
    b(
        "belt.tensioner.path_gain_m_rad",
        1e-3,
        1.0,
        "span path per arm angle",
    ),
    b("belt.tensioner.travel_deg", 0.1, 90.0, "an arm's take-up"),
    b(
        "belt.tensioner.backstop_deg",
        0.0,
        90.0,
        "an arm's back stop",
    ),
    b(
        "friction.coulomb_nm",
        0.0,
        100.0,
        "BSG bearing and fan friction",
    ),
    b("friction.static_nm", 0.0, 100.0, "BSG breakaway friction"),
    b(
        "friction.stribeck_speed_rad_s",
        1e-4,
        100.0,
        "Stribeck speed",
    ),
    b("friction.stribeck_exponent", 0.5, 2.0, "eq. 10's exponent"),
    // Inverter.
    b(
        "inverter.torque_time_constant_s",
        1e-6,
        1.0,
        "a torque loop",
    ),
    b("inverter.max_torque_nm", 0.1, 1000.0, "a BSG"),
    b("inverter.max_power_w", 1.0, 1e6, "a BSG"),
    b(
        "inverter.speed_resolution_rpm",
        1e-12,
        100.0,
        "a speed signal's resolution (tiny ones for linear tests)",
    ),
    b("inverter.speed_noise_rpm", 0.0, 1000.0, "a speed signal's noise"),
    b("inverter.speed_noise_seed", 0.0, 9_007_199_254_740_992.0, "a generator's seed, exact in a float"),
    b(
        "inverter.speed_report_period_s",
        1e-6,
        1.0,
        "a status frame's period",
    ),
    b("inverter.dead_time_s", 0.0, 0.1, "an inverter's dead time"),
    b("inverter.torque_slew_nm_s", 1.0, 1e9, "a torque ramp"),
    b(
        "inverter.speed_filter_s",
        0.0,
        1.0,
        "a speed estimator's lag",
    ),
    b("inverter.dc_link.ocv_v", 1.0, 1000.0, "a battery"),
    b(
        "inverter.dc_link.resistance_ohm",
        0.0,
        10.0,
        "battery and cables",
    ),
    b("inverter.dc_link.nominal_v", 1.0, 1000.0, "a battery"),
    // Engine.
    b(
        "engine.inertia_kg_m2",
        1e-3,
        1e6,
        "crank and flywheel of a car engine: 0.05-0.5 kg m²; up to 1e6 to lock the crank in tests",
    ),
    b("engine.pulley_radius_m", 0.01, 0.5, "a pulley"),
    b("engine.bore_m", 0.01, 0.5, "a cylinder"),
    b("engine.stroke_m", 0.01, 0.5, "a cylinder"),
    b("engine.conrod_m", 0.01, 1.0, "a connecting rod"),
    b("engine.compression_ratio", 1.5, 30.0, "a piston engine"),
    b(
        "engine.polytropic_exponent",
        1.0,
        1.67,
        "isothermal to monatomic",
    ),
    b("engine.intake_pressure_pa", 1000.0, 1e6, "intake pressure"),
    b(
        "engine.ambient_pressure_pa",
        1000.0,
        1e6,
        "crankcase pressure",
    ),
    b("engine.friction_nm", 0.0, 1000.0, "engine friction"),
    b(
        "engine.viscous_friction_nm_s_rad",
        0.0,
        100.0,
        "engine viscous friction",
    ),
    b(
        "engine.friction_regularisation_rad_s",
        1e-4,
        100.0,
        "the friction's linear zone",
    ),
    b(
        "engine.initial_crank_angle_deg",
        -720.0,
        720.0,
        "a crank angle",
    ),
    b("engine.fire_speed_rpm", 1.0, 10_000.0, "an engine speed"),
    b("engine.stall_speed_rpm", 1.0, 10_000.0, "an engine speed"),
    b("engine.idle_speed_rpm", 100.0, 10_000.0, "an engine speed"),
    b(
        "engine.full_load[*][0]",
        0.0,
        20_000.0,
        "an engine speed, rpm",
    ),
    b("engine.full_load[*][1]", 0.0, 5000.0, "a brake torque, N m"),
    b("engine.governor.kp_nm_s_rad", 0.0, 1e4, "a governor gain"),
    b("engine.governor.ti_s", 1e-3, 100.0, "an integral time"),
    b(
        "engine.governor.feedforward_nm",
        -1000.0,
        1000.0,
        "an engine torque",
    ),
    b(
        "engine.governor.torque_lag_s",
        1e-4,
        10.0,
        "manifold filling",
    ),
    b(
        "engine.governor.max_torque_nm",
        0.1,
        5000.0,
        "an engine torque",
    ),
    // ECU.
    b("ecu.cycle_s", 1e-6, 1.0, "a control cycle"),
    b(
        "ecu.loop_delay_s",
        0.0,
        0.1,
        "a loop delay: 100 ms is several periods of the belt modes (15-40 Hz); at most 200 cycles, checked with the cycle",
    ),
    b("ecu.d2", 0.05, 2.0, "a characteristic ratio"),
    b("ecu.d3", 0.05, 2.0, "a characteristic ratio"),
    b("ecu.t_sigma_override_s", 1e-6, 1.0, "an equivalent lag"),
    b("ecu.setpoint_weight", 0.0, 1.0, "a set-point weight"),
    b("ecu.min_stability_margin", 0.0, 0.5, "1 − |z|max"),
    b("ecu.notch_q", 0.05, 100.0, "a notch's quality"),
    b("ecu.fault_reset_s", 0.0, 10.0, "an inverter's fault-reset hold"),
    b("ecu.start.begin_s", 0.0, 86_400.0, "a time"),
    b(
        "ecu.start.crank_speed_rpm",
        1e-6,
        5000.0,
        "a cranking speed (tiny ones for linear tests)",
    ),
    b("ecu.start.reference_ramp_rpm_s", 0.0, 1e6, "a ramp"),
    b("ecu.start.release_s", 0.0, 86_400.0, "a time"),
    b("ecu.start.timeout_s", 1e-3, 86_400.0, "a time"),
    b("ecu.hybrid.boost_min_soc", 0.0, 1.0, "a state of charge"),
    b("ecu.hybrid.fill_threshold_nm", 0.0, 1000.0, "a torque"),
    b("ecu.hybrid.recuperation_nm", 0.0, 1000.0, "a torque"),
    b(
        "ecu.hybrid.recuperation_min_kmh",
        0.0,
        300.0,
        "a car's speed",
    ),
    b(
        "ecu.hybrid.recuperation_max_soc",
        0.0,
        1.0,
        "a state of charge",
    ),
    b("ecu.hybrid.stop_delay_s", 0.0, 3600.0, "a delay"),
    b("ecu.hybrid.torque_rate_nm_s", 1.0, 1e9, "a torque rate"),
    b("ecu.hybrid.belt_damping_zeta", 0.0, 2.0, "a damping ratio"),
    b("ecu.release.ramp_s", 0.0, 60.0, "a ramp"),
    b("ecu.release.friction_fade_s", 0.0, 3600.0, "a fade"),
    b("ecu.release.idle_damping_zeta", 0.0, 2.0, "a damping ratio"),
    b(
        "ecu.release.idle_damping_q",
        0.1,
        20.0,
        "a band-pass quality",
    ),
    b("ecu.release.idle_damping_max_nm", 0.01, 1000.0, "a torque"),
    b(
        "ecu.assumed.belt_stiffness_n_m",
        100.0,
        1e8,
        "as belt.stiffness_n_m",
    ),
    b(
        "ecu.assumed.belt_damping_n_s_m",
        0.0,
        1e5,
        "as belt.damping_n_s_m",
    ),
    b(
        "ecu.assumed.bsg_inertia_kg_m2",
        1e-5,
        1.0,
        "as bsg.inertia_kg_m2",
    ),
    b(
        "ecu.assumed.engine_inertia_kg_m2",
        1e-3,
        10.0,
        "as engine.inertia_kg_m2",
    ),
    b("ecu.assumed.ratio", 0.1, 20.0, "a belt ratio"),
    b("ecu.identify.amplitude_nm", 0.01, 1000.0, "an excitation torque"),
    b("ecu.identify.f_min_hz", 0.01, 1000.0, "a frequency"),
    b("ecu.identify.f_max_hz", 0.02, 5000.0, "a frequency"),
    b("ecu.identify.duration_s", 0.01, 3600.0, "an excitation length"),
    b("ecu.identify.settle_s", 0.0, 600.0, "a wait"),
    b("ecu.identify.period_s", 0.01, 100.0, "a multisine period or analysis segment"),
    b("ecu.identify.seed", 1.0, 32767.0, "an LFSR seed (15 bits)"),
    b(
        "ecu.assumed.torque_time_constant_s",
        1e-6,
        1.0,
        "as inverter.torque_time_constant_s",
    ),
    b(
        "ecu.assumed.dead_time_s",
        0.0,
        0.1,
        "as inverter.dead_time_s",
    ),
    b(
        "ecu.assumed.speed_filter_s",
        0.0,
        1.0,
        "as inverter.speed_filter_s",
    ),
    b(
        "ecu.assumed.bsg_coulomb_nm",
        0.0,
        100.0,
        "as friction.coulomb_nm",
    ),
    // Bus.
    b("bus.plant_cycle_s", 1e-5, 1.0, "an I/O cycle"),
    b("bus.secoc.*.data_id", 0.0, 65_535.0, "a data ID"),
    b(
        "bus.secoc.*.window_ms",
        1.0,
        2e9,
        "ms of clock distance (below half the freshness range, checked with the layout)",
    ),
    b("bus.latency_s", 0.0, 1.0, "a bus latency"),
    b(
        "bus.ecu_phase_s",
        0.0,
        1.0,
        "a phase (below bus.plant_cycle_s, checked with it)",
    ),
    b(
        "bus.monitor.early_fraction",
        0.0,
        1.0,
        "a fraction of the cycle",
    ),
    b("bus.monitor.max_delta_counter", 1.0, 14.0, "a counter jump"),
    b(
        "bus.monitor.sync_frames",
        1.0,
        1000.0,
        "frames to synchronise",
    ),
    // The scheme's width (a byte; 16 bits for crc16, 32 for crc32) is checked with the scheme.
    b(
        "bus.e2e.*.init",
        0.0,
        4_294_967_295.0,
        "a register value of 32 bits at most",
    ),
    b(
        "bus.e2e.*.poly",
        1.0,
        4_294_967_295.0,
        "a CRC polynomial of 32 bits at most",
    ),
    b(
        "bus.e2e.*.xor_out",
        0.0,
        4_294_967_295.0,
        "a register value of 32 bits at most",
    ),
    b(
        "bus.e2e.*.bytes[*]",
        0.0,
        64.0,
        "a byte index in a CAN FD frame",
    ),
    b("bus.e2e.*.data_id", 0.0, 65_535.0, "a 16-bit data ID"),
    b("bus.e2e.*.data_id_list[*]", 0.0, 255.0, "a byte"),
    b(
        "bus.e2e.*.data_id_nibble_bit",
        0.0,
        508.0,
        "a bit position in a CAN FD frame",
    ),
    b("bus.e2e.*.max_delta", 1.0, 255.0, "a counter jump"),
    b(
        "bus.roles.*.scale",
        -1e9,
        1e9,
        "a scale (zero refused with the roles)",
    ),
    b("bus.roles.*.offset", -1e9, 1e9, "an offset"),
    b(
        "bus.roles.*.map.*",
        -2_147_483_648.0,
        4_294_967_295.0,
        "a signal's raw code",
    ),
    // Real time.
    b("rt.fifo_priority", 1.0, 99.0, "SCHED_FIFO priorities"),
    b("rt.cpu", 0.0, 1023.0, "a CPU index"),
    b("rt.cpu_dma_latency_us", 0.0, 1e6, "a latency request"),
    // Safety: no value disables a check (NaN, zero and negative limits are refused).
    b(
        "safety.inverter_max_speed_rpm",
        100.0,
        50_000.0,
        "a BSG's speed (18 000 rpm default)",
    ),
    b(
        "safety.max_request_step_nm",
        0.1,
        2000.0,
        "a torque step (150 N m default)",
    ),
    b(
        "safety.reset_frames",
        1.0,
        1000.0,
        "frames of the re-enable sequence",
    ),
    b(
        "safety.ecu_max_speed_rpm",
        100.0,
        50_000.0,
        "a BSG's speed (20 000 rpm default)",
    ),
    b(
        "safety.ecu_max_reverse_rpm",
        100.0,
        50_000.0,
        "a BSG's backward speed (1 500 rpm default)",
    ),
    b(
        "safety.ecu_max_accel_rpm_s",
        100.0,
        2e6,
        "an acceleration (5e5 rpm/s default; the bare rotor at 75 N m reaches 2.4e5 rpm/s, so above 2e6 the check could never fire)",
    ),
    b(
        "safety.stuck_frames",
        1.0,
        10_000.0,
        "frames (10 s at 1 ms; a longer wait is no stuck check)",
    ),
    b("safety.stuck_min_torque_nm", 0.0, 1000.0, "a torque"),
    b("envelope.max_torque_nm", 0.01, 1000.0, "a torque"),
    b("envelope.max_torque_rate_nm_s", 1.0, 1e12, "a torque rate"),
    b("envelope.max_bsg_speed_rpm", 1.0, 50_000.0, "a BSG's speed"),
    b("envelope.max_torque_time_s", 1e-3, 86_400.0, "a time"),
    b("envelope.disarm_cycles", 1.0, 1000.0, "cycles"),
    b("arming.precondition_cycles", 1.0, 100_000.0, "cycles"),
    b("arming.timeout_s", 1e-3, 3600.0, "a time"),
    b(
        "arming.dc_voltage_min_v",
        6.0,
        1000.0,
        "a DC-link voltage (0 would be no undervoltage check; 6 V is below any traction battery)",
    ),
    b("arming.dc_voltage_max_v", 6.0, 1000.0, "a DC-link voltage"),
    // The car.
    b("vehicle.mass_kg", 50.0, 1e5, "a vehicle"),
    b("vehicle.drag_area_m2", 0.0, 100.0, "C_d A"),
    b(
        "vehicle.rolling_resistance",
        0.0,
        1.0,
        "a rolling-resistance coefficient",
    ),
    b("vehicle.wheel_radius_m", 0.05, 2.0, "a wheel"),
    b("vehicle.driveline_efficiency", 0.01, 1.0, "an efficiency"),
    b(
        "vehicle.wheel_inertia_kg_m2",
        0.0,
        1000.0,
        "wheels and driveline",
    ),
    b("vehicle.gears[*]", 0.05, 50.0, "a gear ratio"),
    b("vehicle.final_drive", 0.1, 50.0, "a final drive ratio"),
    b("vehicle.shift_rpm", 100.0, 20_000.0, "an engine speed"),
    b("vehicle.downshift_rpm", 100.0, 20_000.0, "an engine speed"),
    b("vehicle.shift_time_s", 0.0, 10.0, "a shift"),
    b("vehicle.clutch_max_nm", 1.0, 1e5, "a clutch"),
    b("vehicle.clutch_engage_s", 1e-3, 60.0, "an engagement"),
    b("vehicle.shift_engage_s", 1e-3, 60.0, "an engagement"),
    b("vehicle.creep_kmh", 0.0, 50.0, "a creeping speed"),
    b("vehicle.launch_rpm", 0.0, 20_000.0, "an engine speed"),
    b("vehicle.stall_guard_rpm", 0.0, 20_000.0, "an engine speed"),
    b("vehicle.brake_decel_m_s2", 0.0, 20.0, "a deceleration"),
    b("vehicle.driver.target[*][0]", 0.0, 86_400.0, "a time, s"),
    b("vehicle.driver.target[*][1]", 0.0, 400.0, "a speed, km/h"),
    b("vehicle.driver.kp_per_kmh", 0.0, 100.0, "a driver's gain"),
    b("vehicle.driver.ti_s", 1e-3, 1000.0, "an integral time"),
    b("vehicle.driver.brake_margin_kmh", 0.0, 100.0, "a speed"),
    b("vehicle.battery.capacity_ah", 0.01, 1e4, "a battery"),
    b("vehicle.battery.soc0", 0.0, 1.0, "a state of charge"),
    b("vehicle.battery.ocv_v[*]", 1.0, 1000.0, "a battery voltage"),
    b("vehicle.battery.resistance_ohm", 0.0, 10.0, "a battery"),
    b("vehicle.battery.max_discharge_a", 0.0, 1e5, "a current"),
    b("vehicle.battery.max_charge_a", 0.0, 1e5, "a current"),
    b(
        "vehicle.battery.soc_window[*]",
        0.0,
        1.0,
        "a state of charge",
    ),
];

#[derive(Debug, Clone, PartialEq)]
enum Seg {
    Key(String),
    Idx(usize),
}

#[derive(Debug, Clone, PartialEq)]
enum Pat<'a> {
    Key(&'a str),
    AnyKey,
    Idx(usize),
    AnyIdx,
}

fn parse_pattern(p: &str) -> Vec<Pat<'_>> {
    let mut out = Vec::new();
    for part in p.split('.') {
        let (name, rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if !name.is_empty() {
            out.push(if name == "*" {
                Pat::AnyKey
            } else {
                Pat::Key(name)
            });
        }
        for idx in rest.split('[').filter(|s| !s.is_empty()) {
            let idx = idx.trim_end_matches(']');
            out.push(match idx.parse() {
                Ok(n) => Pat::Idx(n),
                Err(_) => Pat::AnyIdx,
            });
        }
    }
    out
}

fn matches(pat: &[Pat], path: &[Seg]) -> bool {
    pat.len() == path.len()
        && pat.iter().zip(path).all(|(p, s)| match (p, s) {
            (Pat::Key(k), Seg::Key(n)) => k == n,
            (Pat::AnyKey, Seg::Key(_)) => true,
            (Pat::Idx(i), Seg::Idx(j)) => i == j,
            (Pat::AnyIdx, Seg::Idx(_)) => true,
            _ => false,
        })
}

fn display(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Idx(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// The bound of a key path, if the table has one.
pub fn bound_of(key: &str) -> Option<&'static Bound> {
    let path: Vec<Seg> = parse_pattern(key)
        .into_iter()
        .map(|p| match p {
            Pat::Key(k) => Seg::Key(k.to_string()),
            Pat::Idx(i) => Seg::Idx(i),
            Pat::AnyKey => Seg::Key("*".into()),
            Pat::AnyIdx => Seg::Idx(usize::MAX),
        })
        .collect();
    find(&path)
}

fn find(path: &[Seg]) -> Option<&'static Bound> {
    BOUNDS.iter().find(|b| matches(&parse_pattern(b.key), path))
}

/// Checks every number in `v` (a serialized scenario) against its bound: the first offender
/// as (key, why).
pub fn check(v: &toml::Value) -> Result<(), (String, String)> {
    let mut path = Vec::new();
    walk(v, &mut path)
}

/// Every numeric key path in `v`, for the coverage test.
pub fn numeric_keys(v: &toml::Value) -> Vec<String> {
    let mut out = Vec::new();
    let mut path = Vec::new();
    collect(v, &mut path, &mut out);
    out
}

fn collect(v: &toml::Value, path: &mut Vec<Seg>, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(Seg::Key(k.clone()));
                collect(x, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(Seg::Idx(i));
                collect(x, path, out);
                path.pop();
            }
        }
        toml::Value::Integer(_) | toml::Value::Float(_) => out.push(display(path)),
        _ => {}
    }
}

fn walk(v: &toml::Value, path: &mut Vec<Seg>) -> Result<(), (String, String)> {
    let x = match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(Seg::Key(k.clone()));
                walk(x, path)?;
                path.pop();
            }
            return Ok(());
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(Seg::Idx(i));
                walk(x, path)?;
                path.pop();
            }
            return Ok(());
        }
        toml::Value::Integer(i) => *i as f64,
        toml::Value::Float(f) => *f,
        _ => return Ok(()),
    };
    let key = display(path);
    let Some(b) = find(path) else {
        return Err((
            key,
            "no bound is known for this number (a gap in src/config/bounds.rs: please report it)"
                .into(),
        ));
    };
    if !x.is_finite() {
        return Err((key, format!("{x} is not a finite number")));
    }
    if x < b.lo || x > b.hi {
        return Err((
            key,
            format!(
                "{} is outside [{}, {}] ({})",
                num(x),
                num(b.lo),
                num(b.hi),
                b.why
            ),
        ));
    }
    Ok(())
}

/// A number as a person reads it: plain, or with an exponent when very large or small.
pub fn num(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-4..1e7).contains(&a) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_match_keys_indices_and_wildcards() {
        let p = parse_pattern("engine.full_load[*][0]");
        let path = vec![
            Seg::Key("engine".into()),
            Seg::Key("full_load".into()),
            Seg::Idx(3),
            Seg::Idx(0),
        ];
        assert!(matches(&p, &path));
        let mut other = path.clone();
        other[3] = Seg::Idx(1);
        assert!(!matches(&p, &other));
        let p = parse_pattern("bus.e2e.*.data_id");
        let path = vec![
            Seg::Key("bus".into()),
            Seg::Key("e2e".into()),
            Seg::Key("MCU_Command".into()),
            Seg::Key("data_id".into()),
        ];
        assert!(matches(&p, &path));
        assert_eq!(display(&other), "engine.full_load[3][1]");
    }
}

//! The two-mass belt's linear part integrated exactly over a substep (`sim.integrator =
//! "exact"`), the nonlinear torques held at their midpoint values.
//!
//! Over one substep of length h the belt (stiffness, damping, the two inertias) is linear:
//! `ż = A z + B u` with `z = [Δα, ω_BSG, ω_ICE, θ]` and `u = [torque on the BSG rotor, torque on
//! the crank]`. With `u` held over the step the step is exact: `z⁺ = Φ z + Γ u` with `Φ = e^{Ah}`
//! and `Γ = ∫₀ʰ e^{As} ds B`, both taken from one matrix exponential of `[[A, B], [0, 0]] h`
//! (Van Loan; nalgebra's Padé `exp`, on the stack) when the substep, the friction mode or the
//! inertia the clutch adds changes, and cached.
//!
//! What is not linear is evaluated once per substep, at its midpoint where it depends on the
//! state fast, which keeps those terms second order (the linear ones have no error at all):
//! - the engine's gas and combustion torque at `θ + ω_ICE h/2`; its friction at the speed at the
//!   step's start (first order: it is constant beyond ±0.5 rad/s but for the viscous
//!   0.02 N m s/rad, so this matters only as the crank starts or stops);
//! - the BSG's Stribeck friction at the speed predicted for the midpoint (its sign from the
//!   stick/slip mode, as with RK4);
//! - the inverter torque is already the exact mean of its lag over the step.
//!
//! While the rotor sticks, its row of `A` and `B` is zero (friction holds it), the crank moving
//! against the belt alone. The 20 kHz RK4 (`sim.integrator = "rk4"`) stays the reference: the
//! test `tests/integrator.rs` runs every shipped scenario both ways.

use nalgebra::SMatrix;

use super::belt::{MechState, TwoMass};

/// Matrices of one substep: `z⁺ = Φ z + Γ u` (θ's row: its increase).
#[derive(Debug, Clone, Copy)]
struct Discrete {
    h_s: f64,
    extra_j_kg_m2: f64,
    stuck: bool,
    phi: [[f64; 3]; 4],
    gamma: [[f64; 2]; 4],
}

/// Cached discretisations (a few: the two friction modes, a clutch locked or not).
const SLOTS: usize = 4;

/// The exact two-mass step.
#[derive(Debug, Clone)]
pub struct ExactTwoMass {
    mech: TwoMass,
    slots: [Option<Discrete>; SLOTS],
    next: usize,
    last: usize,
}

impl ExactTwoMass {
    /// For a belt.
    pub fn new(mech: TwoMass) -> Self {
        ExactTwoMass {
            mech,
            slots: [None; SLOTS],
            next: 0,
            last: 0,
        }
    }

    /// Advances `x` by `h_s` with the torque on the rotor `bsg_nm` (inverter less friction;
    /// ignored while `stuck`) and on the crank `crank_nm` (engine, clutch) held, the crank's
    /// inertia raised by `extra_j_kg_m2` (a locked clutch). θ is not wrapped here.
    pub fn step(
        &mut self,
        x: &MechState,
        stuck: bool,
        extra_j_kg_m2: f64,
        bsg_nm: f64,
        crank_nm: f64,
        h_s: f64,
    ) -> MechState {
        let d = self.discrete(h_s, stuck, extra_j_kg_m2);
        let z = [x.twist_rad, x.omega_bsg_rad_s, x.omega_ice_rad_s];
        let row = |i: usize| {
            d.phi[i][0] * z[0]
                + d.phi[i][1] * z[1]
                + d.phi[i][2] * z[2]
                + d.gamma[i][0] * bsg_nm
                + d.gamma[i][1] * crank_nm
        };
        MechState {
            twist_rad: row(0),
            omega_bsg_rad_s: if stuck { 0.0 } else { row(1) },
            omega_ice_rad_s: row(2),
            theta_crank_rad: x.theta_crank_rad + row(3),
        }
    }

    /// With the substep `h_s`'s two friction modes discretised already (no clutch), so a
    /// real-time plant's first cycles, the breakaway among them, compute no exponential.
    pub fn prewarmed(mut self, h_s: f64) -> Self {
        self.discrete(h_s, true, 0.0);
        self.discrete(h_s, false, 0.0);
        self
    }

    fn discrete(&mut self, h_s: f64, stuck: bool, extra_j_kg_m2: f64) -> &Discrete {
        let fits =
            |d: &Discrete| d.h_s == h_s && d.stuck == stuck && d.extra_j_kg_m2 == extra_j_kg_m2;
        // The slot used last first: the same one, substep after substep, in the common case.
        if !self.slots[self.last].as_ref().is_some_and(fits) {
            match self.slots.iter().position(|d| d.as_ref().is_some_and(fits)) {
                Some(i) => self.last = i,
                None => {
                    self.slots[self.next] = Some(discretise(&self.mech, h_s, stuck, extra_j_kg_m2));
                    self.last = self.next;
                    self.next = (self.next + 1) % SLOTS;
                }
            }
        }
        match &self.slots[self.last] {
            Some(d) => d,
            None => unreachable!("the slot was just filled"),
        }
    }
}

/// Φ and Γ for one substep (Van Loan: one exponential of the augmented matrix).
fn discretise(m: &TwoMass, h_s: f64, stuck: bool, extra_j_kg_m2: f64) -> Discrete {
    let (i, k, d) = (m.ratio, m.k_t_nm_rad, m.d_t_nms_rad);
    let jb = m.j_bsg_kg_m2;
    let jc = m.j_ice_kg_m2 + extra_j_kg_m2;
    // Columns: Δα, ω_BSG, ω_ICE, θ, u_BSG, u_crank.
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    // Δα' = ω_BSG / i − ω_ICE
    a[(0, 1)] = 1.0 / i;
    a[(0, 2)] = -1.0;
    if !stuck {
        // J_BSG ω_BSG' = u_BSG − m / i, m = k Δα + d (ω_BSG / i − ω_ICE)
        a[(1, 0)] = -k / (i * jb);
        a[(1, 1)] = -d / (i * i * jb);
        a[(1, 2)] = d / (i * jb);
        a[(1, 4)] = 1.0 / jb;
    }
    // J_ICE ω_ICE' = m + u_crank
    a[(2, 0)] = k / jc;
    a[(2, 1)] = d / (i * jc);
    a[(2, 2)] = -d / jc;
    a[(2, 5)] = 1.0 / jc;
    // θ' = ω_ICE
    a[(3, 2)] = 1.0;
    let e = (a * h_s).exp();
    let mut phi = [[0.0; 3]; 4];
    let mut gamma = [[0.0; 2]; 4];
    for r in 0..4 {
        for c in 0..3 {
            phi[r][c] = e[(r, c)];
        }
        gamma[r] = [e[(r, 4)], e[(r, 5)]];
    }
    Discrete {
        h_s,
        extra_j_kg_m2,
        stuck,
        phi,
        gamma,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::plant::belt::paper_table_1 as paper;

    /// Free vibration from a twist, no torques: the analytic solution of the undamped case is a
    /// cosine at Ω0 about the common motion; with damping, the energy decays at the rate the
    /// damped mode gives. Here, against a 1 MHz RK4 of the same equations (its error is ~1e-15).
    #[test]
    fn matches_a_fine_rk4_of_the_same_equations() {
        let m = paper();
        let mut ex = ExactTwoMass::new(m);
        let x0 = MechState {
            twist_rad: 0.01,
            omega_bsg_rad_s: 50.0,
            omega_ice_rad_s: 10.0,
            theta_crank_rad: 0.0,
        };
        let (u_b, u_c) = (3.0, -7.0);
        let h = 1e-3;
        let mut x = x0;
        for _ in 0..50 {
            x = ex.step(&x, false, 0.0, u_b, u_c, h);
        }
        let mut y = x0;
        let n = 50_000;
        let dt = 50.0 * h / n as f64;
        let f = |y: &MechState| {
            let d = m.derivatives(y, u_b, 0.0, u_c);
            [d[0], d[1], d[2], y.omega_ice_rad_s]
        };
        let add = |y: &MechState, k: &[f64; 4], s: f64| MechState {
            twist_rad: y.twist_rad + s * k[0],
            omega_bsg_rad_s: y.omega_bsg_rad_s + s * k[1],
            omega_ice_rad_s: y.omega_ice_rad_s + s * k[2],
            theta_crank_rad: y.theta_crank_rad + s * k[3],
        };
        for _ in 0..n {
            let k1 = f(&y);
            let k2 = f(&add(&y, &k1, dt / 2.0));
            let k3 = f(&add(&y, &k2, dt / 2.0));
            let k4 = f(&add(&y, &k3, dt));
            let k: [f64; 4] =
                std::array::from_fn(|i| (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0);
            y = add(&y, &k, dt);
        }
        assert!((x.twist_rad - y.twist_rad).abs() < 1e-10, "{x:?} {y:?}");
        assert!((x.omega_bsg_rad_s - y.omega_bsg_rad_s).abs() < 1e-8);
        assert!((x.omega_ice_rad_s - y.omega_ice_rad_s).abs() < 1e-8);
        assert!((x.theta_crank_rad - y.theta_crank_rad).abs() < 1e-9);
    }

    /// Undamped, no torque: twist oscillates at Ω0 = sqrt(k (1/(J_BSG i²) + 1/J_ICE)) about the
    /// momentum-conserving common speed; a quarter period from a pure twist it is zero.
    #[test]
    fn undamped_twist_crosses_zero_a_quarter_period_later() {
        let mut m = paper();
        m.d_t_nms_rad = 0.0;
        let (_, _, o0) = m.resonances_rad_s();
        let quarter = std::f64::consts::FRAC_PI_2 / o0;
        let mut ex = ExactTwoMass::new(m);
        let x0 = MechState {
            twist_rad: 0.02,
            ..MechState::default()
        };
        let x = ex.step(&x0, false, 0.0, 0.0, 0.0, quarter);
        assert!(x.twist_rad.abs() < 1e-12, "{x:?}");
        // Momentum (referred to the crank) stays zero.
        let p = m.j_bsg_kg_m2 * m.ratio * x.omega_bsg_rad_s + m.j_ice_kg_m2 * x.omega_ice_rad_s;
        assert!(p.abs() < 1e-12, "{p}");
    }

    /// Stuck rotor: the crank alone on the belt, Ω02 = sqrt(k / J_ICE).
    #[test]
    fn a_stuck_rotor_leaves_the_crank_at_omega02() {
        let mut m = paper();
        m.d_t_nms_rad = 0.0;
        let (_, o02, _) = m.resonances_rad_s();
        let mut ex = ExactTwoMass::new(m);
        let x0 = MechState {
            twist_rad: 0.02,
            ..MechState::default()
        };
        let x = ex.step(&x0, true, 0.0, 5.0, 0.0, std::f64::consts::PI / o02);
        assert!((x.twist_rad + 0.02).abs() < 1e-12, "{x:?}");
        assert_eq!(x.omega_bsg_rad_s, 0.0);
    }

    /// A locked clutch's inertia on the crank: the same fine RK4 check with J_ICE raised; and
    /// switching among more keys than the cache holds (two substeps, both modes, two inertias)
    /// gives, step for step, what a fresh discretisation of each key gives.
    #[test]
    fn clutch_inertia_and_cache_switching_are_exact() {
        let m = paper();
        let extra = 0.9;
        let mut heavy = m;
        heavy.j_ice_kg_m2 += extra;
        let x0 = MechState {
            twist_rad: 0.005,
            omega_bsg_rad_s: 150.0,
            omega_ice_rad_s: 60.0,
            theta_crank_rad: 1.0,
        };
        let mut ex = ExactTwoMass::new(m);
        let x = ex.step(&x0, false, extra, 2.0, 5.0, 2e-3);
        let mut fresh = ExactTwoMass::new(heavy);
        let y = fresh.step(&x0, false, 0.0, 2.0, 5.0, 2e-3);
        for (a, b) in [
            (x.twist_rad, y.twist_rad),
            (x.omega_bsg_rad_s, y.omega_bsg_rad_s),
            (x.omega_ice_rad_s, y.omega_ice_rad_s),
            (x.theta_crank_rad, y.theta_crank_rad),
        ] {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} {b}");
        }
        let keys = [
            (2.5e-4, false, 0.0),
            (2.5e-4, true, 0.0),
            (5e-4, false, 0.0),
            (2.5e-4, false, extra),
            (5e-4, true, extra),
            (2.5e-4, false, 0.0),
        ];
        let mut cached = ExactTwoMass::new(m);
        let mut x = x0;
        for k in 0..60 {
            let (h, stuck, j) = keys[(k * 7) % keys.len()];
            let a = cached.step(&x, stuck, j, 1.0, -3.0, h);
            let b = ExactTwoMass::new(m).step(&x, stuck, j, 1.0, -3.0, h);
            assert_eq!(a, b, "step {k}: h {h}, stuck {stuck}, extra {j}");
            x = a;
        }
    }
}

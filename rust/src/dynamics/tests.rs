//! Tests of the driver with both integrators (moved from the former `simulate` and `adaptive`
//! modules, plus the recording budget and divergence).

use super::test_support::*;
use super::*;
use crate::error::BearingError;
use crate::formation::Formation;

fn dp_options(t_end: f64, rtol: f64, atol: f64) -> SimOptions {
    SimOptions {
        method: Method::Dopri5 {
            atol,
            first_step: None,
            max_step: None,
        },
        rtol,
        record_every: Some(1),
        ..SimOptions::rk4(t_end, None)
    }
}

fn with_steps(mut o: SimOptions, first_step: Option<f64>, max_step: Option<f64>) -> SimOptions {
    if let Method::Dopri5 { atol, .. } = o.method {
        o.method = Method::Dopri5 {
            atol,
            first_step,
            max_step,
        };
    }
    o
}

fn stats(sim: &Simulator) -> AdaptiveStats {
    sim.stats().expect("an adaptive run")
}

fn choice(sim: &Simulator) -> StepChoice {
    sim.choice().expect("an RK4 run")
}

#[test]
fn simulations_agree_across_orderings_and_report_the_users_order() {
    let mut rng = Lcg(31);
    let n = 2500;
    let f = ring_with_chords(&mut rng, n, 2);
    let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.2 * rng.next()).collect();
    let mut opts = options(0.5, Some(0.05));
    opts.record_every = Some(4);
    let mut runs: Vec<Simulator> = [
        AgentOrdering::Identity,
        AgentOrdering::Hilbert,
        AgentOrdering::ReverseCuthillMcKee,
    ]
    .into_iter()
    .map(|o| {
        let mut sim = Simulator::with_ordering(&f, &p0, opts.clone(), o).unwrap();
        while !sim.advance(usize::MAX, None).unwrap() {}
        sim
    })
    .collect();
    let base_records = runs[0].records().clone();
    let base_state = runs[0].state().to_vec();
    assert_eq!(runs[0].operator().ordering(), AgentOrdering::Identity);
    for sim in &mut runs[1..] {
        assert_ne!(sim.operator().ordering(), AgentOrdering::Identity);
        assert!(dist(sim.state(), &base_state) < 1e-13 * norm(&base_state));
        let (a, b) = (sim.records(), &base_records);
        assert_eq!(a.t, b.t);
        assert_eq!(a.steps, b.steps);
        assert!(dist(&a.positions, &b.positions) < 1e-13 * norm(&b.positions));
        for (x, y) in a
            .control_norm
            .iter()
            .zip(&b.control_norm)
            .chain(a.bearing_error.iter().zip(&b.bearing_error))
        {
            assert!((x - y).abs() <= 1e-12 * y.abs());
        }
        assert_eq!(
            &a.positions[..n * 2],
            &p0[..],
            "records are in the user's order"
        );
    }
}

#[test]
fn rk4_converges_with_order_four_to_the_exact_solution() {
    let f = fig5a();
    let p0 = vec![0.3, -1.2, 2.0, 0.7, -0.4, 1.1, 0.9, -2.2];
    let t = 2.0;
    let exact = exact_solution(&f, &p0, t);
    let mut errors = vec![];
    for dt in [0.2, 0.1, 0.05, 0.025] {
        let sim = run_to_end(&f, &p0, options(t, Some(dt)));
        errors.push(dist(sim.state(), &exact));
    }
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(
            (order - 4.0).abs() < 0.15,
            "observed order {order}, errors {errors:?}"
        );
    }
}

#[test]
fn default_step_meets_rtol_on_the_paper_examples_and_undirected_ones() {
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let undirected =
        Formation::new_undirected(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
    for f in [fig4a(), fig5a(), undirected] {
        for (t_end, rtol) in [(10.0, 1e-6), (30.0, 1e-9)] {
            let mut opts = SimOptions::rk4(t_end, None);
            opts.rtol = rtol;
            let mut sim = run_to_end(&f, &p0, opts);
            let c = choice(&sim);
            assert!(c.dt <= c.max_stable_dt && c.error_bound <= rtol * (1.0 + 1e-9));
            let rel = dist(sim.state(), &exact_solution(&f, &p0, t_end)) / norm(&p0);
            assert!(
                rel <= rtol,
                "relative error {rel:e} > rtol {rtol:e} (dt {})",
                c.dt
            );
            assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
            assert_eq!(*sim.records().t.last().unwrap(), t_end);
        }
    }
}

#[test]
fn records_include_start_and_end_and_respect_decimation() {
    let f = fig4a();
    let p0 = square().iter().map(|v| v * 1.3 + 0.1).collect::<Vec<_>>();
    let mut opts = options(1.0, Some(0.03));
    opts.record_every = Some(7);
    let mut sim = run_to_end(&f, &p0, opts.clone());
    let steps = choice(&sim).steps;
    assert_eq!(steps, 34);
    let state = sim.state().to_vec();
    let rec = sim.records().clone();
    assert_eq!(rec.steps, vec![0, 7, 14, 21, 28, 34]);
    assert_eq!(rec.t[0], 0.0);
    assert_eq!(*rec.t.last().unwrap(), 1.0);
    assert_eq!(rec.positions.len(), 6 * 8);
    assert_eq!(&rec.positions[..8], &p0[..]);
    assert_eq!(&rec.positions[40..], &state[..]);
    // Metrics-only recording keeps the same times and values, no positions.
    opts.record_positions = false;
    let mut lean = run_to_end(&f, &p0, opts);
    assert!(lean.records().positions.is_empty());
    assert_eq!(lean.records().control_norm, rec.control_norm);
    assert_eq!(lean.records().bearing_error, rec.bearing_error);
    // The recorded metrics (fused into the next step's first pass) are the definitions
    // evaluated at the recorded positions.
    let op = BearingOperator::new(&f);
    for (k, _) in rec.t.iter().enumerate() {
        let p = &rec.positions[k * 8..(k + 1) * 8];
        let mut lp = vec![0.0; 8];
        op.apply(p, &mut lp);
        assert!((rec.control_norm[k] - norm(&lp)).abs() < 1e-14);
        assert!(
            (rec.bearing_error[k] - f.projected_edge_errors(p).unwrap().iter().sum::<f64>()).abs()
                < 1e-13
        );
    }
}

#[test]
fn default_records_are_bounded_and_evenly_spread() {
    let f = fig4a();
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    // 5000 steps, the default cap of 1000 frames: steps floor(j 5000 / 999), both ends included.
    let mut sim = run_to_end(&f, &p0, SimOptions::rk4(50.0, Some(0.01)));
    assert_eq!(choice(&sim).steps, 5000);
    let rec = sim.records().clone();
    assert_eq!(rec.len(), DEFAULT_MAX_RECORDS);
    assert_eq!((rec.steps[0], *rec.steps.last().unwrap()), (0, 5000));
    assert_eq!(*rec.t.last().unwrap(), 50.0);
    let gaps: Vec<usize> = rec.steps.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.iter().all(|&g| g == 5 || g == 6), "{:?}", &gaps[..10]);
    assert_eq!(rec.positions.len(), DEFAULT_MAX_RECORDS * 8);
    assert!(rec
        .control_norm
        .iter()
        .chain(&rec.bearing_error)
        .all(|v| v.is_finite()));
    // Fewer steps than frames: every step.
    let mut short = run_to_end(&f, &p0, SimOptions::rk4(1.0, Some(0.05)));
    assert_eq!(short.records().steps, (0..=20).collect::<Vec<_>>());
    // An explicit cap, and the adaptive method's time-spaced frames.
    let mut capped = run_to_end(
        &f,
        &p0,
        SimOptions {
            max_records: Some(7),
            ..SimOptions::rk4(50.0, Some(0.01))
        },
    );
    assert_eq!(
        capped.records().steps,
        vec![0, 833, 1666, 2500, 3333, 4166, 5000]
    );
    let mut o = dp_options(50.0, 1e-10, 1e-12);
    o.record_every = None;
    o.max_records = Some(11);
    let mut sim = Simulator::new(&f, &p0, o).unwrap();
    while !sim.advance(usize::MAX, None).unwrap() {}
    let accepted = stats(&sim).accepted;
    let rec = sim.records();
    assert!(
        accepted > 50 && rec.len() <= 11 && rec.len() >= 10,
        "{} of {accepted}",
        rec.len()
    );
    assert_eq!((rec.t[0], *rec.t.last().unwrap()), (0.0, 50.0));
    for (k, &t) in rec.t.iter().enumerate().skip(1) {
        // Each record is the first accepted step at or after a grid time j * 5.
        assert!(
            t >= 5.0 * (k as f64) - 5.0 + 1e-12 || k == rec.len() - 1,
            "{:?}",
            rec.t
        );
    }
}

#[test]
fn oversized_records_are_refused_before_allocating() {
    let f = fig4a();
    let mut o = options(1e6, Some(0.01));
    o.memory_limit = Some(1 << 20);
    match Simulator::new(&f, &square(), o) {
        Err(BearingError::TooLarge(m)) => {
            assert!(m.contains("bytes") && m.contains("record_every"), "{m}")
        }
        other => panic!("expected TooLarge, got {:?}", other.map(|_| ())),
    }
    // Adaptive runs with record_every have no step count in advance: refused while growing.
    let mut o = dp_options(1e4, 1e-12, 1e-14);
    o.memory_limit = Some(4096);
    let mut sim = Simulator::new(&f, &square(), o).unwrap();
    let err = loop {
        match sim.advance(usize::MAX, None) {
            Ok(true) => panic!("finished within 4 kB of records"),
            Ok(false) => {}
            Err(e) => break e,
        }
    };
    assert!(matches!(err, BearingError::TooLarge(_)), "{err:?}");
}

#[test]
fn control_tolerance_stops_early_and_chunks_resume_exactly() {
    let f = fig4a();
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let mut opts = SimOptions::rk4(50.0, None);
    opts.control_tol = Some(1e-6);
    opts.record_every = Some(1000);
    let mut sim = run_to_end(&f, &p0, opts.clone());
    assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
    assert!(sim.step() < choice(&sim).steps);
    let cn = sim.records().control_norm.clone();
    assert!(*cn.last().unwrap() <= 1e-6);
    assert!(cn[..cn.len() - 1].iter().all(|&c| c > 1e-6));
    // Running in small chunks gives bitwise the same result as one go.
    let mut chunked = Simulator::new(&f, &p0, opts).unwrap();
    let mut calls = 0;
    chunked
        .run(37, |_, _| {
            calls += 1;
            true
        })
        .unwrap();
    assert!(calls > 10);
    assert_eq!(chunked.state(), sim.state());
    assert_eq!(chunked.records(), sim.records());
}

#[test]
fn stopping_from_the_callback_keeps_the_current_state_recorded() {
    let f = fig4a();
    let mut opts = SimOptions::rk4(10.0, None);
    opts.record_every = Some(1_000_000);
    let mut sim = Simulator::new(&f, &square(), opts).unwrap();
    let stop = sim.run(100, |step, _| step < 300).unwrap();
    assert_eq!(stop, None);
    assert_eq!(*sim.records().steps.last().unwrap(), 300);
    assert_eq!(sim.records().steps.len(), 2);
}

#[test]
fn undirected_runs_keep_the_centroid_and_decrease_the_energy() {
    let mut rng = Lcg(5);
    for _ in 0..5 {
        let f = random_formation(&mut rng, 6, 3, 0.6, true);
        let p0: Vec<f64> = (0..18).map(|_| 3.0 * rng.next()).collect();
        let mut sim = run_to_end(&f, &p0, SimOptions::rk4(5.0, None));
        let centroid = |p: &[f64]| {
            (0..3)
                .map(|a| (0..6).map(|i| p[i * 3 + a]).sum::<f64>() / 6.0)
                .collect::<Vec<_>>()
        };
        assert!(dist(&centroid(sim.state()), &centroid(&p0)) < 1e-12);
        // p^T L_B p = (1/2) sum over directed edges |P(p_i - p_j)|^2 is nonincreasing.
        let rec = sim.records();
        let energy: Vec<f64> = (0..rec.t.len())
            .map(|k| {
                f.projected_edge_errors(&rec.positions[k * 18..(k + 1) * 18])
                    .unwrap()
                    .iter()
                    .map(|e| e * e)
                    .sum()
            })
            .collect();
        assert!(energy
            .windows(2)
            .all(|w| w[1] <= w[0] * (1.0 + 1e-12) + 1e-300));
    }
}

#[test]
fn empty_edge_set_leaves_agents_in_place() {
    let f = Formation::new(square(), 2, &[]).unwrap();
    let sim = run_to_end(&f, &square(), SimOptions::rk4(3.0, None));
    assert_eq!(choice(&sim).steps, 1);
    assert_eq!(sim.state(), &square()[..]);
    assert_eq!(choice(&sim).error_bound, 0.0);
}

#[test]
fn rejects_bad_options_and_shapes() {
    let f = fig4a();
    assert!(matches!(
        Simulator::new(&f, &[0.0; 6], options(1.0, None)),
        Err(BearingError::InvalidInput(_))
    ));
    assert!(matches!(
        Simulator::new(&f, &[f64::NAN; 8], options(1.0, None)),
        Err(BearingError::InvalidInput(_))
    ));
    let bad = [
        SimOptions {
            record_every: Some(0),
            ..options(1.0, None)
        },
        SimOptions {
            max_records: Some(1),
            record_every: None,
            ..options(1.0, None)
        },
        SimOptions {
            control_tol: Some(-1.0),
            ..options(1.0, None)
        },
        SimOptions {
            control_tol: Some(f64::NAN),
            ..options(1.0, None)
        },
        SimOptions {
            divergence_factor: 1.0,
            ..options(1.0, None)
        },
        SimOptions {
            memory_limit: Some(0),
            ..options(1.0, None)
        },
        options(f64::INFINITY, None),
        options(-1.0, None),
        options(1.0, Some(f64::NAN)),
    ];
    for o in bad {
        match Simulator::new(&f, &square(), o.clone()) {
            Err(BearingError::InvalidParameter(_)) => {}
            other => panic!("{o:?}: {:?}", other.map(|_| ())),
        }
    }
}

// --- Dormand–Prince through the same driver ------------------------------------------------

fn run(f: &Formation, p0: &[f64], opts: SimOptions) -> Simulator {
    run_to_end(f, p0, opts)
}

#[test]
fn dp5_matches_the_exact_solution_within_the_tolerance() {
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let undirected =
        Formation::new_undirected(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
    for f in [fig4a(), fig5a(), undirected] {
        for rtol in [1e-4, 1e-6, 1e-8, 1e-10] {
            let sim = run(&f, &p0, dp_options(10.0, rtol, rtol * 1e-3));
            let exact = exact_solution(&f, &p0, 10.0);
            let rel = dist(sim.state(), &exact) / norm(&p0);
            // Tolerance proportionality: the global error tracks rtol (within a factor 10 here).
            assert!(rel <= 10.0 * rtol, "rtol {rtol:e}: relative error {rel:e}");
            let s = stats(&sim);
            assert!(s.max_error_norm <= 1.0 && s.accepted >= 1);
            assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
            assert_eq!(sim.time(), 10.0);
            assert_eq!(s.evaluations, 2 + 6 * (s.accepted + s.rejected));
        }
    }
}

#[test]
fn dp5_step_count_scales_like_rtol_to_the_minus_one_fifth() {
    // Local error ~ h^5 per step: N ~ rtol^(-1/5) when accuracy (not stability) limits h.
    let f = fig4a();
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let steps: Vec<f64> = [1e-6, 1e-11]
        .iter()
        .map(|&rtol| stats(&run(&f, &p0, dp_options(5.0, rtol, rtol))).accepted as f64)
        .collect();
    let slope = (steps[1] / steps[0]).ln() / (1e5f64).ln();
    assert!((slope - 0.2).abs() < 0.05, "steps {steps:?}, slope {slope}");
}

#[test]
fn dp5_two_agents_follow_the_closed_form() {
    // Agents at (0,0) and (1,0), one edge 0 -> 1: g = e_x, P = diag(0, 1). Only agent 0 moves,
    // its y-offset from agent 1 decays like exp(-t); x coordinates never change.
    let f = Formation::new(vec![0.0, 0.0, 1.0, 0.0], 2, &[0, 1]).unwrap();
    let p0 = [0.3, 2.0, 1.5, -0.5];
    let sim = run(&f, &p0, dp_options(3.0, 1e-9, 1e-12));
    let s = sim.state();
    let dy = (p0[1] - p0[3]) * (-3.0f64).exp();
    assert_eq!((s[0], s[2], s[3]), (0.3, 1.5, -0.5));
    assert!(
        (s[1] - (p0[3] + dy)).abs() < 1e-9 * 2.0,
        "{} vs {}",
        s[1],
        p0[3] + dy
    );
}

#[test]
fn dp5_agrees_with_fixed_step_rk4_on_a_large_reordered_formation() {
    let mut rng = Lcg(41);
    let n = 3000;
    let f = ring_with_chords(&mut rng, n, 2);
    let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.3 * rng.next()).collect();
    let mut o = dp_options(0.5, 1e-8, 1e-10);
    o.record_positions = false;
    let adaptive = run(&f, &p0, o.clone());
    assert_ne!(adaptive.operator().ordering(), AgentOrdering::Identity);
    let fixed = run(
        &f,
        &p0,
        SimOptions {
            rtol: 1e-9,
            record_every: Some(usize::MAX),
            record_positions: false,
            ..SimOptions::rk4(0.5, None)
        },
    );
    let rel = dist(adaptive.state(), fixed.state()) / norm(&p0);
    assert!(rel < 1e-7, "{rel:e}");
    let mut identity = Simulator::with_ordering(&f, &p0, o, AgentOrdering::Identity).unwrap();
    while !identity.advance(usize::MAX, None).unwrap() {}
    assert_eq!(stats(&identity).accepted, stats(&adaptive).accepted);
    assert!(dist(identity.state(), adaptive.state()) < 1e-12 * norm(&p0));
    assert!(stats(&adaptive).accepted < choice(&fixed).steps / 3);
}

#[test]
fn dp5_first_step_respects_the_stability_cap_and_options() {
    let f = fig4a();
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let sim = Simulator::new(&f, &p0, dp_options(100.0, 1e-3, 1e-3)).unwrap();
    let s = stats(&sim);
    let cap = DP5_HALF_DISK_RADIUS / BearingOperator::new(&f).bounds().spectral_radius_bound;
    assert!((s.stable_first_step - cap).abs() < 1e-15 && s.first_step <= cap);
    let o = with_steps(dp_options(100.0, 1e-3, 1e-3), Some(0.01), Some(0.005));
    let mut sim = Simulator::new(&f, &p0, o).unwrap();
    assert_eq!(stats(&sim).first_step, 0.005);
    sim.advance(50, None).unwrap();
    assert!(stats(&sim).max_step <= 0.005);
}

#[test]
fn dp5_records_control_tolerance_and_chunks() {
    let f = fig4a();
    let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
    let mut o = dp_options(200.0, 1e-8, 1e-10);
    o.control_tol = Some(1e-6);
    o.record_every = Some(3);
    let mut sim = run(&f, &p0, o.clone());
    assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
    let rec = sim.records().clone();
    assert!(*rec.control_norm.last().unwrap() <= 1e-6);
    assert!(rec.control_norm[..rec.control_norm.len() - 1]
        .iter()
        .all(|&c| c > 1e-6));
    assert!(rec.steps.windows(2).all(|w| w[1] > w[0]));
    assert!(rec.steps[1..rec.steps.len() - 1].iter().all(|s| s % 3 == 0));
    // Recorded metrics are their definitions at the recorded positions.
    let op = BearingOperator::new(&f);
    for (k, _) in rec.t.iter().enumerate() {
        let p = &rec.positions[k * 8..(k + 1) * 8];
        let mut lp = vec![0.0; 8];
        assert!((rec.control_norm[k] - op.apply(p, &mut lp).sqrt()).abs() < 1e-13);
        assert!(
            (rec.bearing_error[k] - f.projected_edge_errors(p).unwrap().iter().sum::<f64>()).abs()
                < 1e-13
        );
    }
    let mut chunked = Simulator::new(&f, &p0, o).unwrap();
    let mut calls = 0;
    chunked
        .run(2, |_, _| {
            calls += 1;
            true
        })
        .unwrap();
    assert!(calls > 3);
    assert_eq!(chunked.state(), sim.state());
    assert_eq!(chunked.records(), &rec);
}

/// L_B with an eigenvalue of negative real part (the counterexample of the Python tests).
fn unstable() -> Formation {
    Formation::new(
        vec![-1.0, 3.0, -1.0, -2.0, 1.0, 1.0, 3.0, 1.0],
        2,
        &[0, 1, 1, 2, 2, 0, 2, 3, 3, 1],
    )
    .unwrap()
}

#[test]
fn unstable_formations_stop_as_diverged_long_before_overflow() {
    let f = unstable();
    let p0 = vec![-1.5, 0.5, 0.5, 1.5, 1.8, -0.4, -0.6, -1.6];
    for method in [
        Method::Rk4 { dt: Some(0.05) },
        Method::Dopri5 {
            atol: 1e-6,
            first_step: None,
            max_step: None,
        },
    ] {
        let mut o = SimOptions {
            method,
            ..SimOptions::rk4(1e5, None)
        };
        o.record_every = Some(1000);
        let mut sim = run(&f, &p0, o);
        assert_eq!(sim.stop_reason(), Some(StopReason::Diverged), "{method:?}");
        assert!(sim.time() < 1e5);
        let threshold = sim.divergence_threshold();
        assert_eq!(
            threshold,
            DEFAULT_DIVERGENCE_FACTOR * norm(&p0).max(norm(f.positions()))
        );
        let last = norm(sim.state());
        // Growth per step is modest, so the stop comes within a few steps of the threshold.
        assert!(
            last > threshold && last < 2.0 * threshold,
            "{last:e} vs {threshold:e}"
        );
        let step = sim.step();
        let rec = sim.records();
        assert!(rec
            .control_norm
            .iter()
            .chain(&rec.bearing_error)
            .all(|v| v.is_finite()));
        assert_eq!(*rec.steps.last().unwrap(), step);
    }
}

#[test]
fn dp5_rejects_bad_options() {
    let f = fig4a();
    let p0 = square();
    let base = dp_options(1.0, 1e-6, 1e-9);
    let bad = [
        SimOptions {
            t_end: 0.0,
            ..base.clone()
        },
        SimOptions {
            t_end: f64::NAN,
            ..base.clone()
        },
        dp_options(1.0, 0.0, 1e-9),
        dp_options(1.0, 1e-16, 1e-9),
        dp_options(1.0, 1.0, 1e-9),
        dp_options(1.0, f64::NAN, 1e-9),
        dp_options(1.0, 1e-6, 0.0),
        dp_options(1.0, 1e-6, -1.0),
        dp_options(1.0, 1e-6, f64::INFINITY),
        with_steps(base.clone(), Some(0.0), None),
        with_steps(base.clone(), Some(2.0), None),
        with_steps(base.clone(), None, Some(0.0)),
        with_steps(base.clone(), None, Some(f64::NAN)),
        SimOptions {
            record_every: Some(0),
            ..base.clone()
        },
        SimOptions {
            control_tol: Some(-1.0),
            ..base.clone()
        },
    ];
    for o in bad {
        match Simulator::new(&f, &p0, o.clone()) {
            Err(BearingError::InvalidParameter(_)) => {}
            other => panic!("{o:?} accepted: {:?}", other.map(|s| s.stats())),
        }
    }
    assert!(Simulator::new(&f, &p0[..6], base.clone()).is_err());
    assert!(Simulator::new(&f, &[f64::NAN; 8], base.clone()).is_err());
    assert!(Simulator::new(&f, &p0, with_steps(base, None, Some(f64::INFINITY))).is_ok());
}

#[test]
fn dp5_random_directed_formations_meet_the_tolerance() {
    let mut rng = Lcg(43);
    for trial in 0..12 {
        let (n, d) = (3 + trial % 5, 2 + trial % 2);
        let f = random_formation(&mut rng, n, d, 0.6, trial % 3 == 0);
        let p0: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
        let sim = run(&f, &p0, dp_options(3.0, 1e-8, 1e-10));
        let rel = dist(sim.state(), &exact_solution(&f, &p0, 3.0)) / norm(&p0);
        assert!(rel < 1e-7, "trial {trial}: {rel:e}");
    }
}

#[test]
fn huge_wall_time_budgets_and_step_counts_are_fine() {
    let f = fig4a();
    let mut sim = Simulator::new(&f, &square(), SimOptions::rk4(1.0, None)).unwrap();
    assert!(sim
        .advance(usize::MAX, Some(std::time::Duration::MAX))
        .unwrap());
    assert!(sim
        .advance(usize::MAX, Some(std::time::Duration::ZERO))
        .unwrap());
}

#[test]
fn metrics_between_steps_borrow_the_rk4_work_vector_without_changing_the_run() {
    // Records read between chunks fill the pending metrics with the RK4 work vector as scratch
    // (no buffer of the driver's own): the steps after it and the final state are bitwise those
    // of an uninterrupted run, and the last record's control norm is ||L_B p|| of the final
    // state, bitwise.
    let mut rng = Lcg(41);
    for (n, d) in [(3000, 2), (2600, 3)] {
        let f = ring_with_chords(&mut rng, n, d);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.2 * rng.next()).collect();
        let mut opts = options(0.4, Some(0.02));
        opts.record_every = Some(5);
        for form in [Rk4Form::Auto, Rk4Form::Classic] {
            opts.rk4_form = form;
            let whole = run_to_end(&f, &p0, opts.clone());
            let mut chunked = Simulator::new(&f, &p0, opts.clone()).unwrap();
            let mut seen = Vec::new();
            while !chunked.advance(3, None).unwrap() {
                chunked.record_current().unwrap();
                seen.push(chunked.records().control_norm.last().copied().unwrap());
            }
            assert!(seen.len() > 4 && seen.iter().all(|c| c.is_finite() && *c > 0.0));
            assert_eq!(chunked.state(), whole.state(), "{form:?}");
            let mut whole = whole;
            let last = *whole.records().control_norm.last().unwrap();
            let mut out = vec![0.0; n * d];
            let expected = chunked
                .field()
                .target()
                .apply(whole.state(), &mut out)
                .sqrt();
            assert_eq!(last.to_bits(), expected.to_bits(), "{form:?}");
            // The state and metrics stay readable after the run released its work vectors.
            let again = whole.records().clone();
            assert_eq!(&again, whole.records());
            whole.record_current().unwrap();
            assert_eq!(&again, whole.records());
        }
    }
}

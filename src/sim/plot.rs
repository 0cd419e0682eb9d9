//! Plots like the paper's Fig. 8: speeds, BSG torque and belt torque against time, one column
//! per run (stiff | active damping), shared axes so the columns compare at a glance; and like its
//! Fig. 15 for the slip belt: slip at each pulley and the span tensions. SVG, drawn with plotters
//! (no font files needed; the viewer renders the text).

use std::path::Path;

use plotters::prelude::*;

use super::SimRun;

/// The legend box of the project's plots (white, framed) at `pos`.
pub(crate) fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(pos)
        .draw()
        .map_err(|e| e.to_string())
}

type Series<'a> = (&'a str, RGBColor, Box<dyn Fn(&super::TraceRow) -> f64>);

/// Draws a 3-row figure with one column per `(title, run)`.
pub fn fig8(path: &Path, runs: &[(&str, &SimRun)], ratio: f64) -> Result<(), String> {
    let cols = runs.len().max(1) as u32;
    let root = SVGBackend::new(path, (560 * cols, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let rpm = crate::rad_s_to_rpm;
    let all = || runs.iter().flat_map(|(_, r)| r.trace.iter());
    let t_max = all().map(|r| r.t_s).fold(0.0, f64::max).max(1e-3);
    let range = |f: &dyn Fn(&super::TraceRow) -> [f64; 2]| {
        let (lo, hi) = all()
            .flat_map(f)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (-1.0, 1.0)
        }
    };
    let speed_rng = range(&|r| [rpm(r.omega_ice_rad_s), rpm(r.omega_bsg_rad_s / ratio)]);
    let torque_rng = range(&|r| [r.bsg_torque_nm, r.torque_request_nm]);
    let belt_rng = range(&|r| [r.belt_torque_nm, r.belt_torque_nm]);

    let columns = root.split_evenly((1, cols as usize));
    for (col, (title, run)) in columns.iter().zip(runs) {
        let (top, rest) = col.split_vertically(40);
        top.titled(title, ("sans-serif", 20))
            .map_err(|e| e.to_string())?;
        let rows = rest.split_evenly((3, 1));
        let panels: [(&str, (f64, f64), Vec<Series>); 3] = [
            (
                "speed [rpm] (BSG referred to crank)",
                speed_rng,
                vec![
                    ("crank", BLUE, Box::new(move |r| rpm(r.omega_ice_rad_s))),
                    (
                        "BSG / i",
                        RED,
                        Box::new(move |r| rpm(r.omega_bsg_rad_s / ratio)),
                    ),
                    (
                        "reference / i",
                        BLACK,
                        Box::new(move |r| rpm(r.speed_ref_rad_s / ratio)),
                    ),
                ],
            ),
            (
                "BSG torque [N m]",
                torque_rng,
                vec![
                    ("request", BLACK, Box::new(|r| r.torque_request_nm)),
                    ("actual", RED, Box::new(|r| r.bsg_torque_nm)),
                ],
            ),
            (
                "belt torque at crank [N m]",
                belt_rng,
                vec![("belt", BLUE, Box::new(|r| r.belt_torque_nm))],
            ),
        ];
        draw_panels(&rows, panels.into_iter().collect(), run, t_max)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Like the paper's Fig. 15: slip at the crank and BSG pulleys, and the span tensions, one
/// column per run.
pub fn slip(path: &Path, runs: &[(&str, &SimRun)]) -> Result<(), String> {
    let cols = runs.len().max(1) as u32;
    let root = SVGBackend::new(path, (560 * cols, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let all = || runs.iter().flat_map(|(_, r)| r.trace.iter());
    let t_max = all().map(|r| r.t_s).fold(0.0, f64::max).max(1e-3);
    let hi = all()
        .map(|r| r.span_tension_n[0].max(r.span_tension_n[1]))
        .fold(1.0, f64::max);
    let columns = root.split_evenly((1, cols as usize));
    for (col, (title, run)) in columns.iter().zip(runs) {
        let (top, rest) = col.split_vertically(40);
        top.titled(title, ("sans-serif", 20))
            .map_err(|e| e.to_string())?;
        let rows = rest.split_evenly((2, 1));
        let panels: Vec<(&str, (f64, f64), Vec<Series>)> = vec![
            (
                "slip [%] (pulley surface vs belt)",
                (-105.0, 105.0),
                vec![
                    ("crank", BLUE, Box::new(|r| r.slip_crank_pct)),
                    ("BSG", RED, Box::new(|r| r.slip_bsg_pct)),
                ],
            ),
            (
                "span tension [N]",
                (0.0, 1.05 * hi),
                vec![
                    (
                        "span 1 (tight motoring)",
                        RED,
                        Box::new(|r| r.span_tension_n[0]),
                    ),
                    ("span 2", BLUE, Box::new(|r| r.span_tension_n[1])),
                ],
            ),
        ];
        draw_panels(&rows, panels, run, t_max)?;
    }
    root.present().map_err(|e| e.to_string())
}

fn draw_panels(
    rows: &[DrawingArea<SVGBackend, plotters::coord::Shift>],
    panels: Vec<(&str, (f64, f64), Vec<Series>)>,
    run: &SimRun,
    t_max: f64,
) -> Result<(), String> {
    {
        for (area, (label, (y0, y1), series)) in rows.iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .caption(label, ("sans-serif", 15))
                .build_cartesian_2d(0.0..t_max, y0..y1)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .draw()
                .map_err(|e| e.to_string())?;
            for (name, color, f) in series {
                chart
                    .draw_series(LineSeries::new(
                        decimate(run.trace.iter().map(|r| (r.t_s, f(r))).collect()),
                        &color,
                    ))
                    .map_err(|e| e.to_string())?
                    .label(name)
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color));
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    Ok(())
}

/// Like the paper's Fig. 17: several drives overlaid, one colour per run: vehicle speed, crank
/// speed, BSG torque and state of charge against time.
pub fn drive(path: &Path, runs: &[(&str, &[super::TraceRow])]) -> Result<(), String> {
    let root = SVGBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let colours = [RED, BLUE, GREEN, MAGENTA, BLACK, CYAN];
    let t_max = runs
        .iter()
        .flat_map(|(_, r)| r.iter().map(|x| x.t_s))
        .fold(1e-3, f64::max);
    type Get = fn(&super::TraceRow) -> f64;
    let panels: [(&str, Get); 4] = [
        ("vehicle speed [km/h]", |r| r.vehicle_speed_kmh),
        ("crank speed [rpm]", |r| {
            crate::rad_s_to_rpm(r.omega_ice_rad_s)
        }),
        ("BSG torque [N m]", |r| r.bsg_torque_nm),
        ("battery state of charge [%]", |r| r.soc_pct),
    ];
    let areas = root.split_evenly((panels.len(), 1));
    for (area, (label, get)) in areas.iter().zip(panels) {
        let (lo, hi) = runs
            .iter()
            .flat_map(|(_, r)| r.iter().map(get))
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let (lo, hi) = if hi > lo {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        } else {
            (lo - 1.0, lo + 1.0)
        };
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .caption(label, ("sans-serif", 15))
            .build_cartesian_2d(0.0..t_max, lo..hi)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .draw()
            .map_err(|e| e.to_string())?;
        for (k, (name, rows)) in runs.iter().enumerate() {
            let c = colours[k % colours.len()];
            chart
                .draw_series(LineSeries::new(
                    decimate(rows.iter().map(|r| (r.t_s, get(r))).collect()),
                    &c,
                ))
                .map_err(|e| e.to_string())?
                .label(*name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Points a plotted series keeps at most: more than a plot's width in pixels shows nothing more
/// and only grows the SVG.
pub const MAX_PLOT_POINTS: usize = 4000;

/// A series cut to [`MAX_PLOT_POINTS`] by its envelope: in each of `MAX_PLOT_POINTS / 2` equal
/// runs of samples, the lowest and the highest, in time order, so every peak stays visible.
pub fn decimate(points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    if points.len() <= MAX_PLOT_POINTS {
        return points;
    }
    let per = points.len().div_ceil(MAX_PLOT_POINTS / 2);
    let mut out = Vec::with_capacity(MAX_PLOT_POINTS + 2);
    for chunk in points.chunks(per) {
        let lo = chunk.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1));
        let hi = chunk.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1));
        if let (Some(lo), Some(hi)) = (lo, hi) {
            if lo.0 <= hi.0 {
                out.extend([lo, hi]);
            } else {
                out.extend([hi, lo]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A long series is cut to the limit and keeps its extremes and its time order.
    #[test]
    fn decimation_keeps_the_envelope() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|k| {
                let t = k as f64 * 1e-4;
                (t, (t * 50.0).sin() + if k == 77_777 { 5.0 } else { 0.0 })
            })
            .collect();
        let d = decimate(pts.clone());
        assert!(d.len() <= MAX_PLOT_POINTS);
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
        let max = d.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert_eq!(max, pts[77_777].1, "the spike survives");
        let short: Vec<(f64, f64)> = pts[..100].to_vec();
        assert_eq!(decimate(short.clone()), short);
    }
}

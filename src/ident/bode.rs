//! The Bode plot of an identification: the measured response (points, shaded by coherence), the
//! fitted two-mass model (line), the identified Ω02 and Ω0 (vertical lines), and the coherence.
//! SVG, drawn with plotters.

use std::path::Path;

use plotters::prelude::*;

use super::{fit, Identification};

/// Writes the plot to `path`.
pub fn plot(path: &Path, id: &Identification, known: &fit::Known) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (top, rest) = root.split_vertically(40);
    top.titled(
        &format!(
            "{}: torque request -> BSG speed; identified Ω02 {:.1} ± {:.1}, Ω0 {:.1} ± {:.1} rad/s",
            id.scenario,
            id.omega02_rad_s,
            id.omega02_rad_s_ci95,
            id.omega0_rad_s,
            id.omega0_rad_s_ci95
        ),
        ("sans-serif", 18),
    )
    .map_err(|x| e(&x))?;
    let panels = rest.split_evenly((3, 1));
    let f = &id.frf;
    let (f_lo, f_hi) = (
        f.f_hz.first().copied().unwrap_or(1.0).max(1e-3),
        f.f_hz.last().copied().unwrap_or(10.0).max(2e-3),
    );
    let p = fit::params(&id.fit.model, known.ratio);
    let fine: Vec<f64> = (0..=400)
        .map(|k| f_lo * (f_hi / f_lo).powf(k as f64 / 400.0))
        .collect();
    // The fit as it was fitted: the sampled response on the loop's cycle.
    let model: Vec<(f64, rustfft::num_complex::Complex<f64>)> = fine
        .iter()
        .copied()
        .zip(fit::responses(&p, known, &fine))
        .collect();
    let meas: Vec<(f64, rustfft::num_complex::Complex<f64>, f64)> = (0..f.f_hz.len())
        .map(|k| (f.f_hz[k], f.h(k), f.coherence[k]))
        .collect();
    let span = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v
            .filter(|x| x.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        if hi > lo {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        } else {
            (lo - 1.0, lo + 1.0)
        }
    };
    let marks = [
        (id.omega02_rad_s / (2.0 * std::f64::consts::PI), "Ω02"),
        (id.omega0_rad_s / (2.0 * std::f64::consts::PI), "Ω0"),
    ];
    type Get = fn(rustfft::num_complex::Complex<f64>) -> f64;
    use plotters::chart::SeriesLabelPosition as Pos;
    // The legend where a two-mass response leaves room: below the resonance's flank in the
    // magnitude, above the low-frequency phase.
    let rows: [(&str, Get, Pos); 2] = [
        (
            "|G| [dB re 1 rad/s per N m]",
            |c| 20.0 * c.norm().max(1e-300).log10(),
            Pos::LowerRight,
        ),
        ("phase [deg]", |c| c.arg().to_degrees(), Pos::UpperLeft),
    ];
    for (panel, (label, get, pos)) in panels.iter().zip(rows) {
        let yr = span(
            &mut meas
                .iter()
                .map(|m| get(m.1))
                .chain(model.iter().map(|m| get(m.1))),
        );
        let mut c = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d((f_lo..f_hi).log_scale(), yr.0..yr.1)
            .map_err(|x| e(&x))?;
        c.configure_mesh()
            .x_desc("frequency [Hz]")
            .y_desc(label)
            .draw()
            .map_err(|x| e(&x))?;
        c.draw_series(meas.iter().map(|m| {
            let shade = (255.0 * (1.0 - m.2)).clamp(0.0, 200.0) as u8;
            Circle::new((m.0, get(m.1)), 3, RGBColor(shade, shade, 255).filled())
        }))
        .map_err(|x| e(&x))?
        .label("measured (lighter: lower coherence)")
        .legend(|(x, y)| Circle::new((x + 8, y), 3, BLUE.filled()));
        c.draw_series(LineSeries::new(
            model.iter().map(|m| (m.0, get(m.1))),
            RED.stroke_width(2),
        ))
        .map_err(|x| e(&x))?
        .label("two-mass fit")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
        for (fm, name) in marks {
            c.draw_series(LineSeries::new([(fm, yr.0), (fm, yr.1)], BLACK.mix(0.5)))
                .map_err(|x| e(&x))?;
            c.draw_series([Text::new(name, (fm, yr.1), ("sans-serif", 14))])
                .map_err(|x| e(&x))?;
        }
        crate::sim::plot::legend(&mut c, pos)?;
    }
    let mut c = ChartBuilder::on(&panels[2])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d((f_lo..f_hi).log_scale(), 0.0..1.05)
        .map_err(|x| e(&x))?;
    c.configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc("coherence γ²")
        .draw()
        .map_err(|x| e(&x))?;
    c.draw_series(LineSeries::new(meas.iter().map(|m| (m.0, m.2)), BLUE))
        .map_err(|x| e(&x))?;
    c.draw_series(LineSeries::new(
        [(f_lo, super::MIN_COHERENCE), (f_hi, super::MIN_COHERENCE)],
        BLACK.mix(0.4),
    ))
    .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))
}

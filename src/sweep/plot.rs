//! `bsg-hil sweep plot`: one summary key against one grid parameter, one line per value of a
//! second (`--by`), the other parameters held by `--where KEY=VALUE`. SVG with plotters.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::prelude::*;

use super::results::{param_field, Results};

/// What to plot.
#[derive(Debug, Clone)]
pub struct PlotSpec {
    /// A summary key (a `results.csv` column), e.g. `start_vibration_nm`.
    pub y: String,
    /// A numeric grid parameter.
    pub x: String,
    /// A second parameter: one line per value.
    pub by: Option<String>,
    /// Parameters held at one value: (key, value as in results.csv).
    pub filter: Vec<(String, String)>,
}

fn number(v: &str) -> Option<f64> {
    param_field(v).parse::<f64>().ok().filter(|x| x.is_finite())
}

/// The lines: label → (x, y) sorted by x. Errors say what to change.
pub fn series(r: &Results, p: &PlotSpec) -> Result<BTreeMap<String, Vec<(f64, f64)>>, String> {
    let keys = r.grid.keys();
    for k in std::iter::once(&p.x)
        .chain(p.by.iter())
        .chain(p.filter.iter().map(|(k, _)| k))
    {
        if !keys.contains(k) {
            return Err(format!(
                "`{k}` is not a parameter of this grid (its parameters: {})",
                keys.join(", ")
            ));
        }
    }
    let mut out: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    // Each other parameter's values at each (x, --by) point: more than one there and the plot
    // would mix rows (a key zipped with x has one value per x, and is no ambiguity).
    type At = (String, String, String);
    let mut others: BTreeMap<At, std::collections::BTreeSet<String>> = BTreeMap::new();
    let mut y_seen = false;
    let mut matched = false;
    for row in &r.rows {
        let get = |k: &str| {
            row.params
                .iter()
                .find(|(p, _)| p == k)
                .map(|(_, v)| v.as_str())
        };
        // Numbers compare as numbers (33264 holds 33264.0), the rest as written in results.csv.
        let same = |x: &str, v: &str| {
            let x = param_field(x);
            match (x.parse::<f64>(), v.parse::<f64>()) {
                (Ok(a), Ok(b)) => a == b,
                _ => x == v,
            }
        };
        if !p
            .filter
            .iter()
            .all(|(k, v)| get(k).is_some_and(|x| same(x, v)))
        {
            continue;
        }
        matched = true;
        let at_x = get(&p.x).unwrap_or_default().to_string();
        let at_by =
            p.by.as_deref()
                .and_then(get)
                .unwrap_or_default()
                .to_string();
        for (k, v) in &row.params {
            if *k != p.x && Some(k) != p.by.as_ref() && !p.filter.iter().any(|(f, _)| f == k) {
                others
                    .entry((k.clone(), at_x.clone(), at_by.clone()))
                    .or_default()
                    .insert(v.clone());
            }
        }
        let x = get(&p.x)
            .and_then(number)
            .ok_or_else(|| format!("`{}` is not numeric at point {}", p.x, row.index))?;
        let Some(yv) = row.summary.get(&p.y) else {
            continue;
        };
        y_seen = true;
        let Some(y) = yv.as_f64().or_else(|| yv.as_bool().map(|b| b as u8 as f64)) else {
            continue; // null: the figure does not exist at this point (e.g. never reached 750 rpm)
        };
        let label =
            p.by.as_ref()
                .map(|b| format!("{b} = {}", get(b).map(param_field).unwrap_or_default()))
                .unwrap_or_else(|| p.y.clone());
        out.entry(label).or_default().push((x, y));
    }
    if let Some(((k, _, _), v)) = others.iter().find(|(_, v)| v.len() > 1) {
        return Err(format!(
            "the rows also vary in `{k}` ({} values at one x): hold it with --where {k}=VALUE or plot it with --by",
            v.len()
        ));
    }
    if !matched {
        return Err("no row matches the --where values (as results.csv writes them)".into());
    }
    if !y_seen {
        return Err(format!(
            "`{}` is not a summary key of these rows (see the columns of results.csv)",
            p.y
        ));
    }
    if out.is_empty() {
        return Err("no row has a number for it under these --where filters".into());
    }
    for v in out.values_mut() {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(out)
}

/// Draws the plot into `path` (SVG).
pub fn draw(path: &Path, r: &Results, p: &PlotSpec) -> Result<(), String> {
    let lines = series(r, p)?;
    let pts = || lines.values().flatten();
    let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
        (a.min(q.0), b.max(q.0))
    });
    let (y0, y1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
        (a.min(q.1), b.max(q.1))
    });
    let pad = |lo: f64, hi: f64| {
        if hi > lo {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        } else {
            (lo - 0.5 * lo.abs().max(1.0), hi + 0.5 * hi.abs().max(1.0))
        }
    };
    let ((x0, x1), (y0, mut y1)) = (pad(x0, x1), pad(y0, y1));
    // Headroom for the legend (upper right, about 16 px a line and 28 px of frame and gap in a
    // plot area about 470 px high): above every point, so none is hidden under it.
    let legend_frac = ((16.0 * lines.len() as f64 + 28.0) / 470.0).min(0.5);
    y1 = y0 + (y1 - y0) / (1.0 - legend_frac);
    let root = SVGBackend::new(path, (800, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let held: Vec<String> = p.filter.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    let caption = if held.is_empty() {
        format!("{} against {}", p.y, p.x)
    } else {
        format!("{} against {} ({})", p.y, p.x, held.join(", "))
    };
    let mut chart = ChartBuilder::on(&root)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .caption(caption, ("sans-serif", 17))
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(p.x.as_str())
        .y_desc(p.y.as_str())
        .draw()
        .map_err(|e| e.to_string())?;
    let colours = [RED, BLUE, GREEN, MAGENTA, BLACK, CYAN];
    for (k, (label, v)) in lines.iter().enumerate() {
        let c = colours[k % colours.len()];
        chart
            .draw_series(LineSeries::new(v.iter().copied(), &c))
            .map_err(|e| e.to_string())?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c));
        chart
            .draw_series(v.iter().map(|&q| Circle::new(q, 3, c.filled())))
            .map_err(|e| e.to_string())?;
    }
    crate::sim::plot::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(|e| e.to_string())
}

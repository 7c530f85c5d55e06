//! The report's pictures (`pointpolicy run --plots DIR`), SVG: the latency of every accepted
//! cycle over the run, per stage and end to end, with the watchdog's verdict under it; and the
//! histograms of each stage's latency and of the end-to-end one, p50 and p99 marked.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use shared_types::SafetyState;

use crate::monitor::{Observed, STAGES};

type PlotError = Box<dyn std::error::Error>;

const STAGE_COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(20, 20, 20),
];

fn verdict_colour(state: u32) -> RGBColor {
    match SafetyState::try_from(state) {
        Ok(SafetyState::Run) => RGBColor(200, 240, 200),
        Ok(SafetyState::Hold) => RGBColor(255, 230, 160),
        _ => RGBColor(255, 180, 180),
    }
}

/// The value at `q` (0-1) of `sorted`.
fn quantile(sorted: &[f32], q: f64) -> f32 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// Writes `latency.svg` and `latency_histogram.svg` under `dir` (created); returns their paths.
pub fn write(dir: &Path, observed: &Observed, ran_s: f32) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir)?;
    let over_time = dir.join("latency.svg");
    let histogram = dir.join("latency_histogram.svg");
    latency_over_time(&over_time, observed, ran_s)?;
    latency_histogram(&histogram, observed)?;
    Ok(vec![over_time, histogram])
}

fn latency_over_time(path: &Path, o: &Observed, ran_s: f32) -> Result<(), PlotError> {
    let cycles = &o.timeline.cycles;
    let top = cycles
        .iter()
        .map(|(_, s)| s[5])
        .filter(|v| v.is_finite())
        .fold(1.0f32, f32::max)
        * 1.1;
    let end = ran_s.max(cycles.last().map_or(1.0, |c| c.0)).max(1.0);
    let root = SVGBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let (plot, band) = root.split_vertically(480);
    let mut chart = ChartBuilder::on(&plot)
        .caption("latency per accepted cycle (ms)", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f32..end, 0f32..top)?;
    chart
        .configure_mesh()
        .x_desc("seconds since start")
        .y_desc("ms")
        .draw()?;
    for (k, name) in STAGES.iter().enumerate() {
        let points: Vec<(f32, f32)> = cycles
            .iter()
            .filter(|(_, s)| s[k].is_finite())
            .map(|(t, s)| (*t, s[k]))
            .collect();
        if points.is_empty() {
            continue;
        }
        let colour = STAGE_COLOURS[k];
        chart
            .draw_series(LineSeries::new(
                points,
                colour.stroke_width(if k == 5 { 2 } else { 1 }),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;

    // The verdict under it: a band coloured by state (Run green, Hold amber, Stop red).
    let mut strip = ChartBuilder::on(&band)
        .margin_left(60)
        .margin_right(10)
        .caption("verdict: Run / Hold / Stop", ("sans-serif", 14))
        .build_cartesian_2d(0f32..end, 0f32..1f32)?;
    let changes = &o.timeline.verdicts;
    for (i, (t, state)) in changes.iter().enumerate() {
        let until = changes.get(i + 1).map_or(end, |n| n.0);
        strip.draw_series(std::iter::once(Rectangle::new(
            [(*t, 0.0), (until, 1.0)],
            verdict_colour(*state).filled(),
        )))?;
    }
    root.present()?;
    Ok(())
}

/// One histogram per stage and the end-to-end one, each with its p50 and p99 marked: a stage
/// with a long tail shows which one makes the end-to-end tail.
fn latency_histogram(path: &Path, o: &Observed) -> Result<(), PlotError> {
    let root = SVGBackend::new(path, (1200, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 3));
    for (k, (panel, name)) in panels.iter().zip(STAGES).enumerate() {
        let mut values: Vec<f32> = o
            .timeline
            .cycles
            .iter()
            .map(|(_, s)| s[k])
            .filter(|v| v.is_finite())
            .collect();
        values.sort_by(f32::total_cmp);
        histogram_panel(panel, name, &values, STAGE_COLOURS[k])?;
    }
    root.present()?;
    Ok(())
}

fn histogram_panel(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    name: &str,
    sorted: &[f32],
    colour: RGBColor,
) -> Result<(), PlotError> {
    let (p50, p99) = (quantile(sorted, 0.5), quantile(sorted, 0.99));
    let max = sorted.last().copied().unwrap_or(1.0).max(1e-3);
    let bins = 40usize;
    let width = max * 1.05 / bins as f32;
    let mut counts = vec![0u32; bins];
    for v in sorted {
        counts[((v / width) as usize).min(bins - 1)] += 1;
    }
    let highest = counts.iter().copied().max().unwrap_or(1).max(1);
    let top = highest + highest / 10 + 1;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "{name}, {} cycles: p50 {p50:.2} ms, p99 {p99:.2} ms",
                sorted.len()
            ),
            ("sans-serif", 14),
        )
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d(0f32..max * 1.05, 0u32..top)?;
    chart
        .configure_mesh()
        .x_desc("ms")
        .y_desc("cycles")
        .draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = i as f32 * width;
        Rectangle::new([(x0, 0), (x0 + width, c)], colour.mix(0.7).filled())
    }))?;
    for (q, value, mark) in [("p50", p50, GREEN), ("p99", p99, RED)] {
        chart
            .draw_series(LineSeries::new(
                [(value, 0), (value, top)],
                mark.stroke_width(2),
            ))?
            .label(format!("{q} {value:.2} ms"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], mark));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plots_show_every_cycle_its_quantiles_and_the_verdicts() {
        let mut o = Observed::new();
        for i in 0..200u32 {
            let e2e = if i == 150 {
                40.0
            } else {
                5.0 + (i % 10) as f32 * 0.1
            };
            o.timeline
                .cycles
                .push((i as f32 / 6.0, [1.0, 2.0, 1.0, 0.1, f32::NAN, e2e]));
        }
        o.timeline.verdicts.push((0.0, SafetyState::Hold as u32));
        o.timeline.verdicts.push((1.0, SafetyState::Run as u32));
        o.timeline.verdicts.push((20.0, SafetyState::Stop as u32));
        let dir = std::env::temp_dir().join(format!("pp-plots-{}", std::process::id()));
        let files = write(&dir, &o, 34.0).unwrap();
        let over_time = std::fs::read_to_string(&files[0]).unwrap();
        // A line and its legend per stage that has values; the bridge's has none here.
        for (k, c) in STAGE_COLOURS.iter().enumerate() {
            let stroke = format!("stroke=\"#{:02X}{:02X}{:02X}\"", c.0, c.1, c.2);
            let want = if k == 4 { 0 } else { 2 };
            assert_eq!(over_time.matches(&stroke).count(), want, "{}", STAGES[k]);
        }
        for name in [
            "camera",
            "tracker",
            "policy",
            "controller",
            "capture-&gt;command",
        ] {
            assert!(
                over_time.contains(&format!("\n{name}\n")),
                "{name} in the legend"
            );
        }
        assert!(over_time.contains("fill=\"#C8F0C8\""), "a Run band");
        assert!(over_time.contains("fill=\"#FFB4B4\""), "a Stop band");
        let hist = std::fs::read_to_string(&files[1]).unwrap();
        // End to end: 199 of 200 under 6 ms, the one outlier at 40 ms is beyond p99's index.
        assert!(
            hist.contains("capture-&gt;command, 200 cycles: p50 5.50 ms, p99 5.90 ms"),
            "{}",
            &hist[..400]
        );
        // A panel per stage with values, none for the bridge's stage (no values here).
        assert!(hist.contains("tracker, 200 cycles: p50 2.00 ms, p99 2.00 ms"));
        assert!(hist.contains("controller, 200 cycles: p50 0.10 ms"));
        assert!(hist.contains("bridge, 0 cycles"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

//! Figures of the paper, drawn with plotters: the results bar plots (paper Fig. 4, spec 11.2),
//! the time-space diagram of one episode with the ego's belief (paper Fig. 3), training runs'
//! learning curves (against env steps and wall time), and top-down
//! renders of a scene or an episode (spec 14.1: the ego highlighted, every other car coloured
//! (1 - c)·red + c·green). Text uses the bundled DejaVu Sans, so no system font is needed.
//! Every file is drawn to a temporary name beside its target and renamed into place.

use super::error::{bail, ensure, Context, ExperimentError, Result};
use crate::experiment::eval::Frame;
use crate::model::geometry::{
    global_pose, orthogonal_projection, Lane, CAR_LENGTH, CAR_WIDTH, MAIN_LANE_LENGTH,
    MERGE_LANE_LENGTH, ROAD_END,
};
use crate::model::scenario::{Scenario, DT};
use plotters::coord::Shift;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;
use std::path::Path;

const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// A drawing backend's failure (a file that cannot be written, an encoder's error), as its
/// message.
impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for ExperimentError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        ExperimentError::Other(e.to_string())
    }
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
            .unwrap_or_else(|_| panic!("the bundled DejaVu Sans is a valid font"))
    });
}

/// Output format, from the file's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Svg,
    Gif,
}

impl Format {
    pub fn of(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            Some("gif") => Ok(Format::Gif),
            _ => bail!(
                "{}: the output must end in .png, .svg or .gif",
                path.display()
            ),
        }
    }
}

/// Draw into a temporary file with the target's extension (the encoders go by it), then rename.
fn atomically(path: &Path, draw: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .with_context(|| format!("{}: not a file name", path.display()))?;
    let tmp = path.with_file_name(format!(".partial-{name}"));
    draw(&tmp).with_context(|| format!("drawing {}", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A still figure, drawable on any plotters backend.
trait Still {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

/// White background, the figure, and the backend's final write.
fn paint<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &impl Still) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    fig.draw(&root)?;
    root.present()?;
    Ok(())
}

/// Draw a still figure as PNG or SVG (by the extension).
fn still(path: &Path, fig: &impl Still) -> Result<()> {
    register_font();
    match Format::of(path)? {
        Format::Png => atomically(path, |tmp| {
            paint(BitMapBackend::new(tmp, fig.size()).into_drawing_area(), fig)
        }),
        Format::Svg => atomically(path, |tmp| {
            paint(SVGBackend::new(tmp, fig.size()).into_drawing_area(), fig)
        }),
        Format::Gif => bail!("{}: this figure is a still (png or svg)", path.display()),
    }
}

/// One bar of the results figure.
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub ci95: [f64; 2],
    /// the paper's value, marked beside the bar
    pub paper: Option<f64>,
}

/// The paper's Fig. 4: three panels (collisions %, number of steps, time-out failures %), one
/// bar per policy with its 95 % interval, the paper's value as a black diamond beside it.
pub fn barplots(panels: &[(&str, Vec<Bar>)], path: &Path) -> Result<()> {
    still(path, &Bars(panels))
}

struct Bars<'a>(&'a [(&'a str, Vec<Bar>)]);

impl Still for Bars<'_> {
    fn size(&self) -> (u32, u32) {
        (1500, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let panels = self.0;
        // Long policy names do not fit under narrow bars: a legend below names the colours,
        // laid out by the labels' measured widths and wrapped into as many rows as it needs
        // (an ablation grid has 15 cells), the paper's diamond only where a bar has a value.
        let bars = &panels.first().map(|p| &p.1[..]).unwrap_or(&[]);
        let font = (FONT, 15).into_font();
        let style = TextStyle::from(font.clone());
        let mut keys: Vec<(LegendKey, &str)> = bars
            .iter()
            .enumerate()
            .map(|(i, b)| (LegendKey::Colour(i), b.label.as_str()))
            .collect();
        if panels
            .iter()
            .any(|(_, bs)| bs.iter().any(|b| b.paper.is_some()))
        {
            keys.push((LegendKey::Paper, "paper"));
        }
        keys.push((LegendKey::Interval, "95 % interval"));
        let (w, h) = root.dim_in_pixel();
        const ROW_PX: i32 = 26;
        let mut placed: Vec<(i32, i32)> = Vec::with_capacity(keys.len());
        let (mut x, mut row) = (20i32, 0i32);
        for (_, label) in &keys {
            let width = 24 + root.estimate_text_size(label, &style)?.0 as i32 + 28;
            if x > 20 && x + width > w as i32 - 20 {
                (x, row) = (20, row + 1);
            }
            placed.push((x, row));
            x += width;
        }
        let legend_px = (ROW_PX * (row + 1) + 24) as u32;
        let (plots, legend) = root.split_vertically(h.saturating_sub(legend_px));
        let areas = plots.split_evenly((1, panels.len()));
        for (area, (title, bars)) in areas.iter().zip(panels) {
            let n = bars.len();
            let top = bars
                .iter()
                .flat_map(|b| [b.value, b.ci95[1], b.paper.unwrap_or(0.0)])
                .filter(|v| v.is_finite())
                .fold(1.0f64, f64::max)
                * 1.12;
            let mut chart = ChartBuilder::on(area)
                .caption(*title, (FONT, 22))
                .margin(12)
                .x_label_area_size(10)
                .y_label_area_size(48)
                .build_cartesian_2d(-0.6f64..(n as f64 - 0.4), 0f64..top)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_x_axis()
                .y_label_style((FONT, 13))
                .draw()?;
            chart.draw_series(bars.iter().enumerate().map(|(i, b)| {
                let x = i as f64;
                Rectangle::new(
                    [(x - 0.32, 0.0), (x + 0.18, b.value.max(0.0))],
                    palette(i).filled(),
                )
            }))?;
            chart.draw_series(
                bars.iter()
                    .enumerate()
                    .filter(|(_, b)| b.ci95.iter().all(|v| v.is_finite()))
                    .map(|(i, b)| {
                        ErrorBar::new_vertical(
                            i as f64 - 0.07,
                            b.ci95[0].max(0.0),
                            b.value,
                            b.ci95[1].min(top),
                            BLACK.stroke_width(2),
                            10,
                        )
                    }),
            )?;
            chart.draw_series(bars.iter().enumerate().filter_map(|(i, b)| {
                b.paper
                    .map(|p| EmptyElement::at((i as f64 + 0.3, p)) + diamond(6, BLACK.filled()))
            }))?;
        }
        for ((key, label), &(x, row)) in keys.iter().zip(&placed) {
            let y = 16 + ROW_PX * row;
            match *key {
                LegendKey::Colour(i) => {
                    legend.draw(&Rectangle::new(
                        [(x, y), (x + 18, y + 18)],
                        palette(i).filled(),
                    ))?;
                }
                LegendKey::Paper => {
                    legend
                        .draw(&(EmptyElement::at((x + 9, y + 9)) + diamond(6, BLACK.filled())))?;
                }
                LegendKey::Interval => {
                    legend.draw(&PathElement::new(
                        [(x + 9, y - 1), (x + 9, y + 19)],
                        BLACK.stroke_width(2),
                    ))?;
                }
            }
            legend.draw(&Text::new(label.to_string(), (x + 24, y + 2), font.clone()))?;
        }
        Ok(())
    }
}

/// One logged point of a training run (a row of `metrics.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub wall_s: f64,
    /// share of the training episodes of the log window that collided, %
    pub collision_pct: f64,
    /// share that timed out, %
    pub timeout_pct: f64,
}

/// Parse the points of a run's `metrics.csv` (by its column names).
pub fn curve_of_metrics(csv: &str) -> Result<Vec<CurvePoint>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines
        .next()
        .context("metrics.csv is empty")?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("metrics.csv has no column {name}"))
    };
    let (steps, wall, coll, tout) = (
        col("env_steps")?,
        col("wall_s")?,
        col("train/collision_rate")?,
        col("train/timeout_rate")?,
    );
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |k: usize| -> Result<f64> {
                f.get(k)
                    .and_then(|v| v.parse::<f64>().ok())
                    .with_context(|| format!("metrics.csv: bad row `{l}`"))
            };
            Ok(CurvePoint {
                env_steps: num(steps)? as u64,
                wall_s: num(wall)?,
                collision_pct: 100.0 * num(coll)?,
                timeout_pct: 100.0 * num(tout)?,
            })
        })
        .collect()
}

/// Learning curves of one or more labelled runs: the training episodes' collision and
/// time-out rates (a centred mean over 9 log rows) against env steps (top) and against wall
/// time (bottom), one colour per run.
pub fn learning_curves(runs: &[(String, Vec<CurvePoint>)], path: &Path) -> Result<()> {
    ensure!(
        runs.iter().any(|(_, p)| !p.is_empty()),
        "{}: no logged points to draw",
        path.display()
    );
    let bands: Vec<(String, Band)> = runs
        .iter()
        .map(|(label, points)| (label.clone(), Band::of(std::slice::from_ref(points))))
        .collect();
    still(
        path,
        &Bands {
            bands: &bands,
            over_seeds: false,
        },
    )
}

/// The centred mean over 9 log rows of `y` at each point (a row holds the few episodes that
/// ended in its log window).
fn smoothed(points: &[CurvePoint], y: fn(&CurvePoint) -> f64) -> Vec<f64> {
    (0..points.len())
        .map(|k| {
            let w = &points[k.saturating_sub(4)..(k + 5).min(points.len())];
            w.iter().map(y).sum::<f64>() / w.len() as f64
        })
        .collect()
}

/// One curve over seeds: at each log row (the seeds of one config log at the same env steps),
/// the mean env steps and wall time and, for collisions and time-outs, the mean and the
/// standard deviation over the seeds of the smoothed rates.
struct Band {
    env_steps: Vec<f64>,
    wall_s: Vec<f64>,
    /// (mean, standard deviation) per row: collisions %, then time-outs %
    rates: [Vec<(f64, f64)>; 2],
}

impl Band {
    fn of(seeds: &[Vec<CurvePoint>]) -> Band {
        let n = seeds.iter().map(Vec::len).min().unwrap_or(0);
        let mean_sd = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = if v.len() > 1 {
                v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64
            } else {
                0.0
            };
            (m, var.sqrt())
        };
        let column = |f: fn(&CurvePoint) -> f64| -> Vec<(f64, f64)> {
            let smooth: Vec<Vec<f64>> = seeds.iter().map(|p| smoothed(&p[..n], f)).collect();
            (0..n)
                .map(|k| mean_sd(&smooth.iter().map(|s| s[k]).collect::<Vec<_>>()))
                .collect()
        };
        let at = |f: fn(&CurvePoint) -> f64| -> Vec<f64> {
            (0..n)
                .map(|k| seeds.iter().map(|p| f(&p[k])).sum::<f64>() / seeds.len() as f64)
                .collect()
        };
        Band {
            env_steps: at(|q| q.env_steps as f64 / 1e6),
            wall_s: at(|q| q.wall_s),
            rates: [column(|q| q.collision_pct), column(|q| q.timeout_pct)],
        }
    }
}

/// Learning curves with a band over seeds: for each labelled group of runs (the seeds of one
/// cell), the mean over seeds of the training episodes' collision and time-out rates (smoothed
/// as in [`learning_curves`]) with a band of one standard deviation either side, against env
/// steps (top) and against the seeds' mean wall time (bottom).
pub fn learning_curve_bands(groups: &[(String, Vec<Vec<CurvePoint>>)], path: &Path) -> Result<()> {
    ensure!(
        groups.iter().any(|(_, s)| s.iter().any(|p| !p.is_empty())),
        "{}: no logged points to draw",
        path.display()
    );
    let bands: Vec<(String, Band)> = groups
        .iter()
        .map(|(label, seeds)| (format!("{label} ({} seeds)", seeds.len()), Band::of(seeds)))
        .collect();
    still(
        path,
        &Bands {
            bands: &bands,
            over_seeds: true,
        },
    )
}

/// The four panels of a learning-curve figure; `over_seeds`: each curve is a mean over seeds,
/// drawn with its band (otherwise one run each).
struct Bands<'a> {
    bands: &'a [(String, Band)],
    over_seeds: bool,
}

impl Still for Bands<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let bands = self.bands;
        let (plots, legend) = root.split_vertically(root.dim_in_pixel().1 - 50);
        let areas = plots.split_evenly((2, 2));
        let max = |f: fn(&Band) -> &Vec<f64>| {
            bands
                .iter()
                .flat_map(|(_, b)| f(b).iter().copied())
                .fold(1e-6, f64::max)
        };
        let (max_steps, max_wall) = (max(|b| &b.env_steps), max(|b| &b.wall_s));
        type Xs = fn(&Band) -> &Vec<f64>;
        let (wall, band) = if self.over_seeds {
            ("wall time (s), mean over seeds", ", mean ± 1 sd over seeds")
        } else {
            ("wall time (s)", "")
        };
        let panels: [(&str, &str, f64, Xs, usize); 4] = [
            (
                "collisions %",
                "env steps (millions)",
                max_steps,
                |b| &b.env_steps,
                0,
            ),
            (
                "time-outs %",
                "env steps (millions)",
                max_steps,
                |b| &b.env_steps,
                1,
            ),
            ("collisions %", wall, max_wall, |b| &b.wall_s, 0),
            ("time-outs %", wall, max_wall, |b| &b.wall_s, 1),
        ];
        for (area, (title, xlabel, xmax, xs, m)) in areas.iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("training episodes: {title}{band}"), (FONT, 18))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(48)
                .build_cartesian_2d(0f64..xmax, 0f64..100f64)?;
            chart
                .configure_mesh()
                .x_desc(xlabel)
                .label_style((FONT, 13))
                .draw()?;
            for (i, (_, b)) in bands.iter().enumerate() {
                let colour = palette(i + 4);
                let x = xs(b);
                let r = &b.rates[m];
                let upper = x
                    .iter()
                    .zip(r)
                    .map(|(&x, &(m, sd))| (x, (m + sd).min(100.0)));
                let lower = x.iter().zip(r).map(|(&x, &(m, sd))| (x, (m - sd).max(0.0)));
                if self.over_seeds {
                    let outline: Vec<(f64, f64)> = upper.chain(lower.rev()).collect();
                    chart.draw_series(std::iter::once(Polygon::new(
                        outline,
                        colour.mix(0.2).filled(),
                    )))?;
                }
                // Width 1, since plotters draws near-vertical wide strokes with spikes.
                chart.draw_series(LineSeries::new(
                    x.iter().zip(r).map(|(&x, &(m, _))| (x, m)),
                    colour.stroke_width(1),
                ))?;
            }
        }
        let font = (FONT, 15).into_font();
        for (i, (label, _)) in bands.iter().enumerate() {
            let x = 20 + 300 * i as i32;
            if self.over_seeds {
                legend.draw(&Rectangle::new(
                    [(x, 18), (x + 24, 32)],
                    palette(i + 4).mix(0.35).filled(),
                ))?;
            }
            legend.draw(&PathElement::new(
                [(x, 25), (x + 24, 25)],
                palette(i + 4).stroke_width(3),
            ))?;
            legend.draw(&Text::new(label.clone(), (x + 30, 17), font.clone()))?;
        }
        Ok(())
    }
}

/// What a legend entry of the bar figure shows beside its label.
#[derive(Clone, Copy)]
enum LegendKey {
    Colour(usize),
    Paper,
    Interval,
}

fn diamond(r: i32, style: ShapeStyle) -> Polygon<(i32, i32)> {
    Polygon::new(vec![(0, -r), (r, 0), (0, r), (-r, 0)], style)
}

/// Sixteen distinguishable bar colours: the paper's seven rows first (planners blue-grey,
/// learners orange-red-green), then nine more so that the rows beside them and the 15 cells of
/// an ablation grid each get their own.
fn palette(i: usize) -> RGBColor {
    const P: [RGBColor; 16] = [
        RGBColor(52, 101, 164),
        RGBColor(114, 159, 207),
        RGBColor(32, 74, 135),
        RGBColor(136, 138, 133),
        RGBColor(245, 121, 0),
        RGBColor(204, 0, 0),
        RGBColor(78, 154, 6),
        RGBColor(117, 80, 123),
        RGBColor(193, 125, 17),
        RGBColor(0, 150, 150),
        RGBColor(233, 120, 190),
        RGBColor(160, 160, 0),
        RGBColor(143, 89, 2),
        RGBColor(173, 127, 168),
        RGBColor(138, 226, 52),
        RGBColor(46, 52, 54),
    ];
    P[i % P.len()]
}

/// Colour of a car with cooperation level c (spec 14.1): (1 - c)·red + c·green.
pub fn cooperation_colour(c: f64) -> RGBColor {
    let c = c.clamp(0.0, 1.0);
    RGBColor(
        ((1.0 - c) * 220.0) as u8,
        (c * 170.0 + (1.0 - c) * 20.0) as u8,
        20,
    )
}

const EGO_COLOUR: RGBColor = RGBColor(0, 144, 188);

/// The paper's Fig. 3: position along the main lane against time, one line per car coloured by
/// its cooperation level, the ego thick and blue (its ramp position projected orthogonally onto
/// the main lane, spec 1.2), the merge point dashed; below, the ego's belief in the cooperation of
/// each car it observed (lines in the car's true colour).
pub fn trajectory(frames: &[Frame], dt: f64, title: &str, path: &Path) -> Result<()> {
    ensure!(!frames.is_empty(), "no frames to draw");
    still(path, &Trajectory { frames, dt, title })
}

struct Trajectory<'a> {
    frames: &'a [Frame],
    dt: f64,
    title: &'a str,
}

impl Still for Trajectory<'_> {
    fn size(&self) -> (u32, u32) {
        let belief = self.frames.iter().any(|f| f.belief.is_some());
        (1000, if belief { 800 } else { 540 })
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let (frames, dt, title) = (self.frames, self.dt, self.title);
        let t_end = ((frames.len().max(2) - 1) as f64 * dt).max(dt);
        let has_belief = frames.iter().any(|f| f.belief.is_some());
        let (upper, lower) = if has_belief {
            root.split_vertically(520)
        } else {
            root.split_vertically(root.dim_in_pixel().1)
        };
        let mut chart = ChartBuilder::on(&upper)
            .caption(title, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..t_end, 0f64..ROAD_END)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("position along the main lane (m)")
            .label_style((FONT, 14))
            .draw()?;
        let n = frames[0].scenario.n_cars();
        for k in 0..n {
            let colour = cooperation_colour(frames[0].scenario.cooperation[k]);
            // One segment between wrap-arounds, so the ring does not draw a line back.
            let mut seg: Vec<(f64, f64)> = Vec::new();
            for (i, f) in frames.iter().enumerate() {
                let s = f.scenario.car_s()[k];
                if seg.last().is_some_and(|&(_, prev)| s < prev - 50.0) {
                    chart.draw_series(LineSeries::new(seg.drain(..), colour.stroke_width(2)))?;
                }
                seg.push((i as f64 * dt, s));
            }
            chart.draw_series(LineSeries::new(seg, colour.stroke_width(2)))?;
        }
        chart.draw_series(DashedLineSeries::new(
            [(0.0, MAIN_LANE_LENGTH), (t_end, MAIN_LANE_LENGTH)],
            8,
            6,
            BLACK.stroke_width(1),
        ))?;
        chart.draw_series(std::iter::once(Text::new(
            "merge point",
            (0.02 * t_end, MAIN_LANE_LENGTH + 2.0),
            (FONT, 14),
        )))?;
        let ego: Vec<(f64, f64)> = frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let e = f.scenario.ego;
                (i as f64 * dt, orthogonal_projection(e.lane, e.s))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(ego, EGO_COLOUR.stroke_width(5)))?
            .label("ego")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], EGO_COLOUR.stroke_width(5)));
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("car, c = 1")
            .legend(|(x, y)| {
                PathElement::new(
                    [(x, y), (x + 20, y)],
                    cooperation_colour(1.0).stroke_width(2),
                )
            });
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("car, c = 0")
            .legend(|(x, y)| {
                PathElement::new(
                    [(x, y), (x + 20, y)],
                    cooperation_colour(0.0).stroke_width(2),
                )
            });
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()?;
        if has_belief {
            let mut chart = ChartBuilder::on(&lower)
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(0f64..t_end, 0f64..1f64)?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc("belief Pr(c = 1)")
                .label_style((FONT, 14))
                .draw()?;
            for k in 0..n {
                let line: Vec<(f64, f64)> = frames
                    .iter()
                    .enumerate()
                    .filter_map(|(i, f)| Some((i as f64 * dt, *f.belief.as_ref()?.get(k)?)))
                    .collect();
                // Cars the ego never learned about stay at the prior: leave them out.
                if line.iter().all(|&(_, b)| (b - line[0].1).abs() < 1e-9) {
                    continue;
                }
                let colour = cooperation_colour(frames[0].scenario.cooperation[k]);
                chart.draw_series(LineSeries::new(line, colour.stroke_width(2)))?;
            }
        }
        Ok(())
    }
}

/// World window of the top-down view, m (global frame of spec 1.2: merge point at the origin).
const VIEW_X: (f64, f64) = (-102.0, 52.0);
const VIEW_Y: (f64, f64) = (-24.0, 6.0);
const PX_PER_M: f64 = 7.0;

fn view_size() -> (u32, u32) {
    (
        ((VIEW_X.1 - VIEW_X.0) * PX_PER_M) as u32,
        ((VIEW_Y.1 - VIEW_Y.0) * PX_PER_M) as u32 + 30,
    )
}

/// The corners of a vehicle's footprint at a global pose.
fn footprint(x: f64, y: f64, heading: f64) -> Vec<(f64, f64)> {
    let (c, s) = (heading.cos(), heading.sin());
    let (hl, hw) = (CAR_LENGTH / 2.0, CAR_WIDTH / 2.0);
    [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)]
        .iter()
        .map(|&(dx, dy)| (x + c * dx - s * dy, y + s * dx + c * dy))
        .collect()
}

/// One top-down frame: road, ramp, cars coloured by cooperation, the ego, the belief above each
/// car when given, and a caption.
fn draw_scene<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    sc: &Scenario,
    belief: Option<&[f64]>,
    caption: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&RGBColor(30, 30, 30))?;
    let mut chart = ChartBuilder::on(root)
        .caption(caption, (FONT, 16).into_font().color(&WHITE))
        .build_cartesian_2d(VIEW_X.0..VIEW_X.1, VIEW_Y.0..VIEW_Y.1)?;
    let lane_px = (3.0 * PX_PER_M) as u32;
    let asphalt = RGBColor(110, 110, 110);
    let main: Vec<(f64, f64)> = [0.0, ROAD_END]
        .iter()
        .map(|&s| {
            let (x, y, _) = global_pose(Lane::Main, s);
            (x, y)
        })
        .collect();
    let ramp: Vec<(f64, f64)> = [0.0, MERGE_LANE_LENGTH]
        .iter()
        .map(|&s| {
            let (x, y, _) = global_pose(Lane::Merge, s);
            (x, y)
        })
        .collect();
    chart.draw_series(LineSeries::new(ramp, asphalt.stroke_width(lane_px)))?;
    chart.draw_series(LineSeries::new(main, asphalt.stroke_width(lane_px)))?;
    chart.draw_series(std::iter::once(Circle::new(
        (0.0, 0.0),
        3,
        RGBColor(220, 40, 40).filled(),
    )))?;
    for k in 0..sc.n_cars() {
        let (x, y, h) = global_pose(Lane::Main, sc.car_s()[k]);
        chart.draw_series(std::iter::once(Polygon::new(
            footprint(x, y, h),
            cooperation_colour(sc.cooperation[k]).filled(),
        )))?;
        if let Some(b) = belief.and_then(|b| b.get(k)) {
            chart.draw_series(std::iter::once(Text::new(
                format!("{b:.2}"),
                (x - 2.5, y + 4.0),
                (FONT, 13).into_font().color(&WHITE),
            )))?;
        }
    }
    let (x, y, h) = global_pose(sc.ego.lane, sc.ego.s);
    chart.draw_series(std::iter::once(Polygon::new(
        footprint(x, y, h),
        EGO_COLOUR.filled(),
    )))?;
    Ok(())
}

fn frame_caption(sc: &Scenario, dt: f64) -> String {
    format!(
        "t = {:.1} s   ego: {} lane, s = {:.1} m, v = {:.2} m/s, a = {:.1} m/s²",
        sc.t as f64 * dt,
        match sc.ego.lane {
            Lane::Merge => "merge",
            Lane::Main => "main",
        },
        sc.ego.s,
        sc.ego.v,
        sc.ego.a
    )
}

/// A top-down picture of one scene (PNG or SVG).
pub fn scene(sc: &Scenario, path: &Path) -> Result<()> {
    still(
        path,
        &Top {
            sc,
            belief: None,
            caption: frame_caption(sc, DT),
        },
    )
}

/// One top-down frame as an RGB image in memory, row-major `height x width x 3` bytes, with
/// its `(width, height)` in pixels: the frame `scene` writes to a PNG, for Gymnasium's
/// `render_mode="rgb_array"`. `belief` (one estimate per car) is printed above the cars.
pub fn scene_rgb(sc: &Scenario, belief: Option<&[f64]>) -> Result<(Vec<u8>, (u32, u32))> {
    register_font();
    let (w, h) = view_size();
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw_scene(&root, sc, belief, &frame_caption(sc, DT))?;
        root.present()?;
    }
    Ok((buf, (w, h)))
}

struct Top<'a> {
    sc: &'a Scenario,
    belief: Option<&'a [f64]>,
    caption: String,
}

impl Still for Top<'_> {
    fn size(&self) -> (u32, u32) {
        view_size()
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw_scene(root, self.sc, self.belief, &self.caption)
    }
}

/// A top-down animation of an episode (GIF, 6 frames per second as the reference's make_gif),
/// or its last frame as a still (PNG or SVG).
pub fn episode(frames: &[Frame], path: &Path) -> Result<()> {
    ensure!(!frames.is_empty(), "no frames to draw");
    register_font();
    if Format::of(path)? != Format::Gif {
        let last = frames.last().expect("not empty");
        return still(
            path,
            &Top {
                sc: &last.scenario,
                belief: last.belief.as_deref(),
                caption: frame_caption(&last.scenario, DT),
            },
        );
    }
    atomically(path, |tmp| {
        let root = BitMapBackend::gif(tmp, view_size(), 1000 / 6)
            .map_err(|e| ExperimentError::Other(e.to_string()))?
            .into_drawing_area();
        for f in frames {
            draw_scene(
                &root,
                &f.scenario,
                f.belief.as_deref(),
                &frame_caption(&f.scenario, DT),
            )?;
            root.present()?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(rates: &[f64], wall_per_row: f64) -> Vec<CurvePoint> {
        rates
            .iter()
            .enumerate()
            .map(|(k, &r)| CurvePoint {
                env_steps: 1000 * (k as u64 + 1),
                wall_s: wall_per_row * (k as f64 + 1.0),
                collision_pct: r,
                timeout_pct: 100.0 - r,
            })
            .collect()
    }

    #[test]
    fn bands_are_the_mean_and_spread_of_the_smoothed_seeds() {
        // Constant rates, so smoothing leaves them: seeds at 10 % and 30 % collisions give a
        // mean of 20 and a standard deviation of 14.142 at every row; the shorter seed sets the
        // rows, the wall times are averaged.
        let seeds = [run(&[10.0; 5], 1.0), run(&[30.0; 4], 3.0)];
        let b = Band::of(&seeds);
        assert_eq!(b.env_steps, [0.001, 0.002, 0.003, 0.004]);
        assert_eq!(b.wall_s, [2.0, 4.0, 6.0, 8.0]);
        for (&(m, sd), &(tm, tsd)) in b.rates[0].iter().zip(&b.rates[1]) {
            assert!((m - 20.0).abs() < 1e-12 && (sd - 200f64.sqrt()).abs() < 1e-9);
            assert!((tm - 80.0).abs() < 1e-12 && (tsd - sd).abs() < 1e-9);
        }
        // One seed: no spread.
        assert!(Band::of(&seeds[..1]).rates[0]
            .iter()
            .all(|&(_, sd)| sd == 0.0));
    }

    #[test]
    fn smoothing_is_a_centred_mean_over_nine_rows() {
        let p = run(&[0.0, 0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0);
        let s = smoothed(&p, |q| q.collision_pct);
        // Row 0 averages rows 0-4; row 4 averages rows 0-8; row 9 averages rows 5-9.
        assert_eq!((s[0], s[4], s[9]), (18.0, 10.0, 0.0));
    }
}

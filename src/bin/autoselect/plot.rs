//! `autoselect plot`: the figures people look at, as PNG or SVG (by the
//! output's extension), drawn with plotters and the DejaVu Sans font
//! compiled in (no system fonts needed):
//! - `selection`: the AutoSelect paper's Fig. 6 for one sequence from a
//!   `track --dump-selection` file: detection scores per frame, kept and
//!   dropped marked apart, with the learned tau line (frame selection) or
//!   points coloured by lambda (instance selection);
//! - `bev`: bird's-eye-view tracks of one results file (optionally with the
//!   ground truth), one colour a track id, the ego camera at the origin;
//! - `sweep`: sMOTA and MOTA against recall over the confidence sweep, from
//!   `eval --curve-csv`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use autoselect::kitti;
use autoselect::kitti::eval::selection::parse_selection_dump;
use autoselect::kitti::eval::SWEEP_CSV_HEADER;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::common::CliError;

#[derive(clap::Args, Debug)]
pub struct PlotArgs {
    #[command(subcommand)]
    pub figure: Figure,
}

#[derive(clap::Subcommand, Debug)]
pub enum Figure {
    /// Fig. 6: detection scores per frame with the learned selection.
    Selection {
        /// A `track --dump-selection` CSV file.
        dump: PathBuf,
        /// The sequence to draw [default: the file's first].
        #[arg(long)]
        seq: Option<String>,
        /// Output file (.png or .svg).
        #[arg(long)]
        out: PathBuf,
    },
    /// Bird's-eye-view tracks of a results file (x right, z forward, metres).
    Bev {
        /// A KITTI tracking results file (`NNNN.txt`).
        results: PathBuf,
        /// The sequence's ground-truth labels, drawn in grey.
        #[arg(long)]
        labels: Option<PathBuf>,
        /// Output file (.png or .svg).
        #[arg(long)]
        out: PathBuf,
    },
    /// sMOTA and MOTA against recall, from `eval --curve-csv`.
    Sweep {
        /// An `eval --curve-csv` file.
        curve: PathBuf,
        /// Output file (.png or .svg).
        #[arg(long)]
        out: PathBuf,
    },
}

const SIZE: (u32, u32) = (1000, 600);
const KEPT: RGBColor = RGBColor(31, 119, 180);
const DROPPED: RGBColor = RGBColor(214, 39, 40);

pub fn run(args: &PlotArgs) -> Result<(), CliError> {
    // The font the text styles below name ("sans-serif"), compiled in.
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| CliError::Usage("the compiled-in DejaVu Sans font is invalid".into()))?;
    let (out, figure) = match &args.figure {
        Figure::Selection { dump, seq, out } => (
            out,
            Drawing::Selection(read_selection(dump, seq.as_deref())?),
        ),
        Figure::Bev {
            results,
            labels,
            out,
        } => {
            let tracks = kitti::read_results(results)?;
            let truth = labels.as_deref().map(kitti::read_labels).transpose()?;
            let name = results.file_name().unwrap_or(results.as_os_str());
            let title = format!("{}: tracks in bird's-eye view", name.to_string_lossy());
            (
                out,
                Drawing::Bev {
                    title,
                    tracks,
                    truth,
                },
            )
        }
        Figure::Sweep { curve, out } => (out, Drawing::Sweep(read_curve(curve)?)),
    };
    let failed = |e: String| CliError::Io {
        path: out.clone(),
        action: "cannot draw",
        source: std::io::Error::other(e),
    };
    match out.extension().and_then(|e| e.to_str()) {
        Some("png") => {
            let root = BitMapBackend::new(out, SIZE).into_drawing_area();
            figure.draw(&root).map_err(|e| failed(e.to_string()))?;
            root.present().map_err(|e| failed(e.to_string()))?;
        }
        Some("svg") => {
            let root = SVGBackend::new(out, SIZE).into_drawing_area();
            figure.draw(&root).map_err(|e| failed(e.to_string()))?;
            root.present().map_err(|e| failed(e.to_string()))?;
        }
        _ => {
            return Err(CliError::Usage(format!(
                "--out {}: the file name must end in .png or .svg",
                out.display()
            )))
        }
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// One sequence of a selection dump.
struct Selection {
    seq: String,
    /// (frame, score, kept, tau or lambda)
    rows: Vec<(u32, f64, bool, Option<f64>)>,
    /// Frame selection: every detection of a frame has the frame's value.
    frame_level: bool,
}

fn parse_error(path: &Path, line: usize, message: String) -> CliError {
    CliError::Usage(format!("{}:{line}: {message}", path.display()))
}

fn read_text(path: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(path).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        action: "cannot read",
        source,
    })
}

fn field<T: std::str::FromStr>(
    path: &Path,
    line: usize,
    fields: &[&str],
    index: usize,
    name: &str,
) -> Result<T, CliError> {
    let text = fields.get(index).copied().unwrap_or("");
    text.parse()
        .map_err(|_| parse_error(path, line, format!("field {name}: cannot parse {text:?}")))
}

fn read_selection(path: &Path, seq: Option<&str>) -> Result<Selection, CliError> {
    let all = parse_selection_dump(&read_text(path)?, path)?;
    let mut chosen: Option<String> = seq.map(str::to_string);
    let mut rows = Vec::new();
    for row in all {
        let name = chosen.get_or_insert_with(|| row.sequence.clone());
        if row.sequence == *name {
            rows.push((row.frame, row.score, row.kept, row.tau_or_lambda));
        }
    }
    let seq = chosen.unwrap_or_default();
    if rows.is_empty() {
        return Err(CliError::Usage(format!(
            "{}: no detections of sequence {seq:?}",
            path.display()
        )));
    }
    let mut per_frame: BTreeMap<u32, Vec<Option<f64>>> = BTreeMap::new();
    for &(frame, _, _, value) in &rows {
        per_frame.entry(frame).or_default().push(value);
    }
    let frame_level = per_frame
        .values()
        .all(|v| v.windows(2).all(|w| w[0] == w[1]));
    Ok(Selection {
        seq,
        rows,
        frame_level,
    })
}

/// One (class, IoU) curve of `eval --curve-csv`: (recall, sMOTA, MOTA).
type Curves = BTreeMap<String, Vec<(f64, f64, f64)>>;

fn read_curve(path: &Path) -> Result<Curves, CliError> {
    let text = read_text(path)?;
    let mut curves = Curves::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let n = i + 1;
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != SWEEP_CSV_HEADER.split(',').count() {
            return Err(parse_error(
                path,
                n,
                format!("expected the columns {SWEEP_CSV_HEADER}"),
            ));
        }
        curves
            .entry(format!("{} IoU {}", f[0], f[1]))
            .or_default()
            .push((
                field(path, n, &f, 3, "recall")?,
                field(path, n, &f, 4, "sMOTA")?,
                field(path, n, &f, 5, "MOTA")?,
            ));
    }
    Ok(curves)
}

enum Drawing {
    Selection(Selection),
    Bev {
        title: String,
        tracks: Vec<kitti::Label>,
        truth: Option<Vec<kitti::Label>>,
    },
    Sweep(Curves),
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn range(values: impl Iterator<Item = f64>, margin: f64) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if lo.is_finite() && hi.is_finite() {
        (lo - margin)..(hi + margin)
    } else {
        0.0..1.0
    }
}

impl Drawing {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        match self {
            Drawing::Selection(s) => draw_selection(root, s),
            Drawing::Bev {
                title,
                tracks,
                truth,
            } => draw_bev(root, title, tracks, truth.as_deref()),
            Drawing::Sweep(curves) => draw_sweep(root, curves),
        }
    }
}

fn draw_selection<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Selection,
) -> DrawResult<DB> {
    let frames = s.rows.iter().map(|r| r.0).max().unwrap_or(0);
    let values = s.rows.iter().filter_map(|r| r.3).filter(|_| s.frame_level);
    let y = range(s.rows.iter().map(|r| r.1).chain(values), 0.5);
    let kind = if s.frame_level {
        "frame-level tau"
    } else {
        "instance-level lambda"
    };
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "sequence {}: detection scores and the learned selection ({kind})",
                s.seq
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..f64::from(frames + 1), y)?;
    chart
        .configure_mesh()
        .x_desc("frame")
        .y_desc("detection score")
        .label_style(("sans-serif", 15))
        .draw()?;
    let dropped = s.rows.iter().filter(|r| !r.2);
    let kept = s.rows.iter().filter(|r| r.2);
    if s.frame_level {
        chart
            .draw_series(kept.map(|r| Circle::new((f64::from(r.0), r.1), 3, KEPT.filled())))?
            .label("kept")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, KEPT.filled()));
    } else {
        // Colour by lambda: red (0) to blue (1).
        let colour = |l: f64| {
            let t = l.clamp(0.0, 1.0);
            RGBColor(
                (214.0 * (1.0 - t) + 31.0 * t) as u8,
                (39.0 * (1.0 - t) + 119.0 * t) as u8,
                (40.0 * (1.0 - t) + 180.0 * t) as u8,
            )
        };
        chart
            .draw_series(kept.map(|r| {
                Circle::new(
                    (f64::from(r.0), r.1),
                    3,
                    colour(r.3.unwrap_or(0.0)).filled(),
                )
            }))?
            .label("kept (colour: lambda, red 0 .. blue 1)")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, KEPT.filled()));
    }
    chart
        .draw_series(
            dropped.map(|r| Cross::new((f64::from(r.0), r.1), 4, DROPPED.stroke_width(2))),
        )?
        .label("dropped")
        .legend(|(x, y)| Cross::new((x + 10, y), 4, DROPPED.stroke_width(2)));
    if s.frame_level {
        let mut tau: BTreeMap<u32, f64> = BTreeMap::new();
        for r in &s.rows {
            if let Some(t) = r.3 {
                tau.insert(r.0, t);
            }
        }
        chart
            .draw_series(LineSeries::new(
                tau.iter().map(|(&f, &t)| (f64::from(f), t)),
                BLACK.stroke_width(2),
            ))?
            .label("learned threshold tau")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
}

/// The footprint of a box in bird's-eye view: (x, z) corners.
fn footprint(b: &autoselect::pipeline::geometry::Box3d) -> Vec<(f64, f64)> {
    let (s, c) = b.ry.sin_cos();
    [
        (1.0, 1.0),
        (1.0, -1.0),
        (-1.0, -1.0),
        (-1.0, 1.0),
        (1.0, 1.0),
    ]
    .iter()
    .map(|&(u, v)| {
        let (dx, dz) = (u * b.l / 2.0, v * b.w / 2.0);
        // rot_y turns the length axis from camera x towards -z.
        (b.x + dx * c + dz * s, b.z - dx * s + dz * c)
    })
    .collect()
}

/// The boxes of each track id (DontCare regions, id -1, left out).
fn by_id(labels: &[kitti::Label]) -> BTreeMap<i64, Vec<&kitti::Label>> {
    let mut m: BTreeMap<i64, Vec<&kitti::Label>> = BTreeMap::new();
    for l in labels.iter().filter(|l| l.track_id >= 0) {
        m.entry(l.track_id).or_default().push(l);
    }
    m
}

fn draw_bev<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    tracks: &[kitti::Label],
    truth: Option<&[kitti::Label]>,
) -> DrawResult<DB> {
    let all = tracks
        .iter()
        .chain(truth.unwrap_or(&[]))
        .filter(|l| l.track_id >= 0);
    let x = range(all.clone().map(|l| l.box3d.x).chain([0.0]), 3.0);
    let z = range(all.map(|l| l.box3d.z).chain([0.0]), 3.0);
    // Equal metres on both axes: widen the narrower range.
    let aspect = f64::from(SIZE.0 - 80) / f64::from(SIZE.1 - 90);
    let (x, z) = {
        let (w, h) = (x.end - x.start, z.end - z.start);
        if w / h < aspect {
            let pad = (h * aspect - w) / 2.0;
            ((x.start - pad)..(x.end + pad), z)
        } else {
            let pad = (w / aspect - h) / 2.0;
            (x, (z.start - pad)..(z.end + pad))
        }
    };
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x, z)?;
    chart
        .configure_mesh()
        .x_desc("x (m, right)")
        .y_desc("z (m, forward)")
        .label_style(("sans-serif", 15))
        .draw()?;
    if let Some(truth) = truth {
        let grey = RGBColor(170, 170, 170);
        for (i, (_, t)) in by_id(truth).into_iter().enumerate() {
            let series = chart.draw_series(LineSeries::new(
                t.iter().map(|l| (l.box3d.x, l.box3d.z)),
                grey.stroke_width(5),
            ))?;
            if i == 0 {
                series.label("ground truth").legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(5))
                });
            }
        }
    }
    for (id, t) in by_id(tracks) {
        let colour = Palette99::pick(id as usize).to_rgba();
        chart.draw_series(LineSeries::new(
            t.iter().map(|l| (l.box3d.x, l.box3d.z)),
            colour.stroke_width(2),
        ))?;
        if let Some(last) = t.last() {
            chart.draw_series(std::iter::once(PathElement::new(
                footprint(&last.box3d),
                colour.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{id}"),
                (last.box3d.x, last.box3d.z),
                ("sans-serif", 13),
            )))?;
        }
    }
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (0.0, 0.0),
            9,
            BLACK.filled(),
        )))?
        .label("ego camera")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
}

fn draw_sweep<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    curves: &Curves,
) -> DrawResult<DB> {
    let y = range(
        curves
            .values()
            .flatten()
            .flat_map(|p| [p.1, p.2])
            .chain([0.0, 1.0]),
        0.02,
    );
    let mut chart = ChartBuilder::on(root)
        .caption(
            "confidence sweep: sMOTA and MOTA against recall",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..1f64, y)?;
    chart
        .configure_mesh()
        .x_desc("recall")
        .y_desc("sMOTA (solid), MOTA (dashed)")
        .label_style(("sans-serif", 15))
        .draw()?;
    for (i, (name, points)) in curves.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.0, p.1)),
                colour.stroke_width(2),
            ))?
            .label(format!("{name} sMOTA"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(DashedLineSeries::new(
                points.iter().map(|p| (p.0, p.2)),
                6,
                4,
                colour.stroke_width(2),
            ))?
            .label(format!("{name} MOTA"))
            .legend(move |(x, y)| {
                // Dashed as the curve: two strokes with a gap.
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], colour.stroke_width(2))
                    + PathElement::new(vec![(12, 0), (20, 0)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
}

//! The calibration report: one self-contained HTML file (inline CSS, charts as inline SVG,
//! no script, no external fonts, images or links) with the setup and conventions, the
//! iteration-error chart of the paper's Fig. 4, the per-stop residuals, the results table
//! with uncertainty, the stops used and excluded, the diagnostics and the validation
//! measurement when given, and the software version and date.
//!
//! [`render_html`] is pure string generation from a [`ReportInput`], which `railcal report`
//! and the workbench both fill; [`write_report`] is the only I/O (an atomic write). Every
//! text that comes from a file (names, notes, metadata) goes through [`escape_html`].
//! Lengths are in mm, angles in degrees; results are in the frame of stop 0.

mod svg;
pub mod time;

use std::path::Path;
use std::str::FromStr;

use crate::i18n::tr;

use crate::files::{self, FileError};
use crate::model::{Calibration, IterationRecord, Method, Session};
use crate::solver::diagnostics::{Diagnostics, Verdict};
use crate::solver::measure::{Measurement, PARALLEL_TOLERANCE_DEG, Sigma};
use crate::solver::solution::{MIN_POINTS_PER_STOP, StopResidual};
use crate::solver::sphere_find::SphereDetection;

pub use time::{
    civil_from_days, days_from_civil, format_rfc3339, format_utc, rfc3339_now, unix_now, utc_now,
};

use svg::{Axis, COLOURS, Chart, EXCLUDED, Swatch};

/// Everything the report shows. The CLI fills it from files (a calibration and the sphere
/// found again in its session, `src/cli/report.rs`). The workbench fills it from its state:
///
/// - `calibration`: `solution.to_calibration()` (kept in a local: the input borrows it);
///   `radius_sigma_mm`: `solution.radius_sigma_mm`; `calibration_source`: the exported
///   file's name or "solved in the workbench".
/// - `detection`: `Some(&detection)` (circle radii, arcs and the finder's notes per stop).
/// - `stop_residuals`: `&solution.stops` (the stops used), or, to show the unticked stops'
///   bars too (greyed), `solver::solution::stop_residuals(&detection.stop_points(),
///   &solution.model())`.
/// - `included`: the include box of every session stop (false where no sphere was found).
/// - `iterations`: `[("joint", &joint.iterations), ("paper", &paper.iterations)]`, the
///   solutions it has, the reported one first.
/// - `diagnostics`: `Some(&diagnostics)` when run; `validation`: `Some(ValidationInput {
///   source, measurement: &measurement, nominal })` after a measurement.
/// - `notes`: `solution.warnings` as text; `software_version`:
///   `env!("CARGO_PKG_VERSION")`; `generated_at`: [`utc_now()`].
#[derive(Debug, Clone)]
pub struct ReportInput<'a> {
    /// Where the session came from (a file name), shown as given.
    pub session_source: &'a str,
    /// The calibration session.
    pub session: &'a Session,
    /// Where the calibration came from (a file name, or "solved in the workbench").
    pub calibration_source: &'a str,
    /// The calibration reported.
    pub calibration: &'a Calibration,
    /// 1-σ of the radius when it was estimated (a calibration file does not hold it).
    pub radius_sigma_mm: Option<f64>,
    /// The sphere found in the session: circle fits and arcs per stop, finder notes.
    pub detection: Option<&'a SphereDetection>,
    /// Residual statistics per stop under the calibration's model, any order, at most one
    /// per stop index (stops without are listed with no residual).
    pub stop_residuals: &'a [StopResidual],
    /// Per session stop: whether the calibration used it. A stop beyond the end of the
    /// slice counts as used when it has a residual.
    pub included: &'a [bool],
    /// Error curves (the paper's Fig. 4): (label, E_m records), one per method shown; the
    /// first is the calibration's own.
    pub iterations: &'a [(&'a str, &'a [IterationRecord])],
    /// The diagnostics of the session, when run.
    pub diagnostics: Option<&'a Diagnostics>,
    /// A validation measurement of a known object, when made.
    pub validation: Option<ValidationInput<'a>>,
    /// Things the reader should know (finder and solver warnings, how the diagnostics
    /// were made), one sentence each.
    pub notes: Vec<String>,
    /// The software version (`env!("CARGO_PKG_VERSION")`).
    pub software_version: &'a str,
    /// When the report was made, e.g. [`utc_now`].
    pub generated_at: String,
}

/// A validation measurement (`railcal measure`, the paper's section 2.2) for the report.
#[derive(Debug, Clone)]
pub struct ValidationInput<'a> {
    /// Where the validation session came from.
    pub source: &'a str,
    /// The planes and pairs measured with the calibration.
    pub measurement: &'a Measurement,
    /// Nominal values to check (may be empty).
    pub nominal: Vec<NominalCheck>,
}

/// What a nominal value is: an angle between normals or a distance of parallel planes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NominalKind {
    /// Angle between the planes' normals, degrees.
    AngleDeg,
    /// Separation of near-parallel planes, mm.
    DistanceMm,
}

impl NominalKind {
    /// "angle" or "distance".
    pub fn as_str(self) -> &'static str {
        match self {
            NominalKind::AngleDeg => "angle",
            NominalKind::DistanceMm => "distance",
        }
    }

    /// "°" or " mm".
    fn unit(self) -> &'static str {
        match self {
            NominalKind::AngleDeg => "°",
            NominalKind::DistanceMm => " mm",
        }
    }
}

/// A nominal value of a pair of planes and its tolerance: PASS when the measurement is
/// within `tolerance` of `nominal`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalCheck {
    /// One plane's index.
    pub a: usize,
    /// The other plane's index.
    pub b: usize,
    /// Angle or distance.
    pub kind: NominalKind,
    /// The nominal value (degrees or mm).
    pub nominal: f64,
    /// The largest accepted |measured − nominal| (degrees or mm).
    pub tolerance: f64,
}

/// A [`NominalCheck`] against a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalOutcome {
    /// The measured value.
    pub measured: f64,
    /// Its 1-σ (fit and direction in quadrature).
    pub sigma: f64,
    /// measured − nominal.
    pub deviation: f64,
    /// |deviation| ≤ tolerance.
    pub pass: bool,
}

impl NominalCheck {
    /// The check against `m`; `None` when the pair is not there (or, for a distance, not
    /// near-parallel).
    pub fn evaluate(&self, m: &Measurement) -> Option<NominalOutcome> {
        let (a, b) = (self.a.min(self.b), self.a.max(self.b));
        let pair = m.pairs.iter().find(|p| p.a == a && p.b == b)?;
        let (measured, sigma) = match self.kind {
            NominalKind::AngleDeg => (pair.angle_deg, pair.angle_sigma_deg.total()),
            NominalKind::DistanceMm => (pair.distance_mm?, pair.distance_sigma_mm?.total()),
        };
        let deviation = measured - self.nominal;
        Some(NominalOutcome {
            measured,
            sigma,
            deviation,
            pass: deviation.abs() <= self.tolerance,
        })
    }
}

impl FromStr for NominalCheck {
    type Err = String;

    /// `A-B:angle:VALUE:TOL` or `A-B:distance:VALUE:TOL`, e.g. `0-1:distance:220:0.5`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let usage = || format!("expected A-B:angle|distance:VALUE:TOLERANCE, got {s:?}");
        let parts: Vec<&str> = s.split(':').map(str::trim).collect();
        let [pair, kind, value, tol] = parts.as_slice() else {
            return Err(usage());
        };
        let (a, b) = pair.split_once('-').ok_or_else(usage)?;
        let index = |t: &str| {
            t.trim()
                .parse::<usize>()
                .map_err(|_| format!("{t:?} is not a plane index"))
        };
        let (a, b) = (index(a)?, index(b)?);
        if a == b {
            return Err(format!("{pair:?}: a pair needs two different planes"));
        }
        let kind = match *kind {
            "angle" => NominalKind::AngleDeg,
            "distance" => NominalKind::DistanceMm,
            other => return Err(format!("{other:?}: expected angle or distance")),
        };
        let number = |t: &str| {
            t.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{t:?} is not a finite number"))
        };
        let (nominal, tolerance) = (number(value)?, number(tol)?);
        if tolerance < 0.0 {
            return Err(format!("tolerance {tolerance}: must be >= 0"));
        }
        Ok(NominalCheck {
            a,
            b,
            kind,
            nominal,
            tolerance,
        })
    }
}

/// Escapes text for HTML element content and quoted attribute values: `& < > " '`.
///
/// ```
/// assert_eq!(railcal::report::escape_html("<b>\"a\" & b</b>"), "&lt;b&gt;&quot;a&quot; &amp; b&lt;/b&gt;");
/// ```
pub fn escape_html(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Writes the report atomically (temporary file, then rename).
///
/// # Errors
/// The OS error, naming `path`.
pub fn write_report(path: &Path, html: &str) -> Result<(), FileError> {
    files::write_atomic(path, html.as_bytes())
}

/// `x` with `digits` decimals, "-" when not finite.
fn num(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "-".to_owned()
    }
}

/// `[x, y, z]` with `digits` decimals.
fn vec3(v: [f64; 3], digits: usize) -> String {
    format!(
        "[{}, {}, {}]",
        num(v[0], digits),
        num(v[1], digits),
        num(v[2], digits)
    )
}

/// `value ± total (fit …, v …)`, or `value ± fit` without a direction contribution.
fn with_sigma(value: f64, s: &Sigma, digits: usize, with_v: bool) -> String {
    if with_v {
        format!(
            "{} ± {} <span class=\"muted\">(fit {}, v {})</span>",
            num(value, digits),
            num(s.total(), digits),
            num(s.fit, digits),
            num(s.direction, digits)
        )
    } else {
        format!("{} ± {}", num(value, digits), num(s.fit, digits))
    }
}

/// A two-column row: a fixed label and ready HTML.
fn kv(out: &mut String, key: &str, value_html: &str) {
    out.push_str(&format!("<tr><th>{key}</th><td>{value_html}</td></tr>\n"));
}

/// A JSON value of free metadata as short text.
fn json_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A `<figure>` with its chart and one-sentence caption.
fn figure(out: &mut String, id: &str, svg: &str, caption: &str) {
    out.push_str(&format!(
        "<figure id=\"{id}\">\n{svg}\n<figcaption>{caption}</figcaption>\n</figure>\n"
    ));
}

const STYLE: &str = "\
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,Helvetica,Arial,sans-serif;\
color:#222;max-width:60rem;margin:2rem auto;padding:0 1rem;line-height:1.45}\
h1{font-size:1.6rem;margin-bottom:.2rem}h2{font-size:1.2rem;margin-top:2rem;\
border-bottom:1px solid #ddd;padding-bottom:.2rem}\
table{border-collapse:collapse;margin:.6rem 0;font-size:.9rem}\
th,td{border:1px solid #ddd;padding:.2rem .5rem;text-align:left;vertical-align:top}\
thead th{background:#f3f3f3}tbody th{background:#fafafa;font-weight:600}\
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}\
tr.excluded td{color:#888;background:#f7f7f7}\
.muted{color:#777}.sub{color:#555;margin-top:0}\
.ok{color:#17803d;font-weight:600}.warn{color:#b35c00;font-weight:600}\
.fail{color:#c62828;font-weight:600}.na{color:#777}\
figure{margin:1rem 0}figcaption{font-size:.9rem;color:#444;margin-top:.3rem}\
svg.chart{width:100%;height:auto;font-family:inherit}\
svg .tick{font-size:11px;fill:#444}svg .axis{font-size:12px;fill:#222}\
svg .legend{font-size:12px;fill:#222}\
ul.notes li{margin:.2rem 0}\
footer{margin-top:2.5rem;border-top:1px solid #ddd;padding-top:.5rem;color:#666;font-size:.85rem}\
@media print{body{margin:0;max-width:none}h2{break-after:avoid}figure,table{break-inside:avoid}}";

/// What the report knows about one session stop.
struct StopRow<'a> {
    index: usize,
    rail_mm: f64,
    travel_mm: f64,
    revolutions: usize,
    residual: Option<&'a StopResidual>,
    /// Sphere points found (detection), else the residual's count.
    sphere_points: Option<usize>,
    /// Fitted circle radius and arc.
    circle_radius_mm: Option<f64>,
    arc_deg: Option<f64>,
    used: bool,
    note: Option<String>,
}

fn stop_rows<'a>(input: &ReportInput<'a>) -> Vec<StopRow<'a>> {
    let travel = input.session.travel_mm();
    input
        .session
        .stops
        .iter()
        .enumerate()
        .map(|(i, stop)| {
            let residual = input.stop_residuals.iter().find(|r| r.stop_index == i);
            let detected = input
                .detection
                .and_then(|d| d.stops.iter().find(|s| s.stop_index == i));
            let circle = detected.and_then(|d| d.circle);
            let used = input.included.get(i).copied().unwrap_or(residual.is_some());
            let sphere_points = detected
                .map(|d| d.points_mm.len())
                .or(residual.map(|r| r.points));
            let note = match (detected.and_then(|d| d.note.clone()), used) {
                (Some(n), _) => Some(n),
                (None, true) => None,
                (None, false) if sphere_points.unwrap_or(0) >= MIN_POINTS_PER_STOP => {
                    Some(tr!("left out of the calibration").to_owned())
                }
                (None, false) => Some(tr!("no sphere points").to_owned()),
            };
            StopRow {
                index: i,
                rail_mm: stop.rail_mm,
                travel_mm: travel.get(i).copied().unwrap_or(f64::NAN),
                revolutions: stop.scans.len(),
                residual,
                sphere_points,
                circle_radius_mm: residual
                    .and_then(|r| r.fitted_circle_radius_mm)
                    .or(circle.map(|c| c.circle.radius_mm)),
                arc_deg: circle.map(|c| c.arc_deg),
                used,
                note,
            }
        })
        .collect()
}

/// Renders the whole report: one self-contained HTML document.
pub fn render_html(input: &ReportInput<'_>) -> String {
    let rows = stop_rows(input);
    let c = input.calibration;
    let mut out = String::with_capacity(64 * 1024);
    out.push_str(&format!(
        "<!DOCTYPE html>\n<html lang=\"{}\">\n<head>\n<meta charset=\"utf-8\">\n",
        crate::i18n::language().code()
    ));
    out.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    out.push_str(&format!(
        "<meta name=\"generator\" content=\"railcal {}\">\n",
        escape_html(input.software_version)
    ));
    out.push_str(&tr!(
        "<title>railcal calibration report: {}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape_html(input.session_source)
    ));
    out.push_str(tr!("<h1>Calibration report</h1>\n"));
    out.push_str(&tr!("<p class=\"sub\">Session <code>{}</code>, calibration <code>{}</code>; generated {} by railcal {}.</p>\n",
        escape_html(input.session_source),
        escape_html(input.calibration_source),
        escape_html(&input.generated_at),
        escape_html(input.software_version)
    ));
    let used = rows.iter().filter(|r| r.used).count();
    out.push_str(&tr!("<p><strong>v = {}</strong> ± {}° (1σ cone), {}° from the scan-plane normal; E = {} mm over {} points in {} stops ({} method).</p>\n",
        vec3(c.direction, 6),
        num(c.direction_uncertainty_deg, 4),
        num(c.angle_from_scan_normal_deg, 4),
        num(c.mean_abs_residual_mm, 4),
        c.points_used,
        c.stops_used,
        match c.method {
            Method::Joint => tr!("joint"),
            Method::Paper => tr!("paper"),
        }
    ));
    setup_section(&mut out, input, &rows);
    results_section(&mut out, input, &rows);
    charts_section(&mut out, input, &rows);
    stops_section(&mut out, &rows, used);
    if let Some(d) = input.diagnostics {
        diagnostics_section(&mut out, d);
    }
    if let Some(v) = &input.validation {
        validation_section(&mut out, v);
    }
    let detection_notes = input.detection.map_or(&[][..], |d| &d.warnings[..]);
    if !(input.notes.is_empty() && detection_notes.is_empty()) {
        out.push_str(tr!("<h2 id=\"notes\">Notes</h2>\n<ul class=\"notes\">\n"));
        for n in input.notes.iter().chain(detection_notes) {
            out.push_str(&format!("<li>{}</li>\n", escape_html(n)));
        }
        out.push_str("</ul>\n");
    }
    out.push_str(&tr!(
        "<footer>railcal {} · generated {} · the paper method: Liu C., Luo Y., Wang Y., Sun L., \
         \"2D LiDAR Calibration of Linear Movement Based on Standard Sphere\", Journal of \
         Shenyang Ligong University, 2025(6), DOI 10.3969/j.issn.1003-1251.2025.06.006; the \
         joint maximum-likelihood solver is railcal's.</footer>\n</body>\n</html>\n",
        escape_html(input.software_version),
        escape_html(&input.generated_at)
    ));
    out
}

fn setup_section(out: &mut String, input: &ReportInput<'_>, rows: &[StopRow<'_>]) {
    let s = input.session;
    out.push_str(tr!(
        "<h2 id=\"setup\">Setup and conventions</h2>\n<table class=\"kv\">\n"
    ));
    if let Some(when) = &s.captured_utc {
        kv(out, tr!("captured"), &escape_html(when));
    }
    if let Some(l) = &s.lidar {
        let mut text = escape_html(l.model.as_deref().unwrap_or(tr!("unnamed")));
        if let Some(q) = l.range_resolution_mm {
            text.push_str(&tr!(", range resolution {} mm", num(q, 3)));
        }
        if let Some(a) = l.angle_step_deg {
            text.push_str(&tr!(", angle step {}°", num(a, 3)));
        }
        for (k, v) in &l.extra {
            text.push_str(&format!(
                ", {} {}",
                escape_html(k),
                escape_html(&json_text(v))
            ));
        }
        kv(out, tr!("lidar"), &text);
    } else {
        kv(
            out,
            tr!("lidar"),
            tr!("<span class=\"muted\">not recorded</span>"),
        );
    }
    if let Some(r) = &s.rail {
        let mut text = escape_html(r.model.as_deref().unwrap_or(tr!("unnamed")));
        if let Some(a) = &r.axis {
            text.push_str(&tr!(", axis {}", escape_html(a)));
        }
        for (k, v) in &r.extra {
            text.push_str(&format!(
                ", {} {}",
                escape_html(k),
                escape_html(&json_text(v))
            ));
        }
        kv(out, tr!("rail"), &text);
    } else {
        kv(
            out,
            tr!("rail"),
            tr!("<span class=\"muted\">not recorded</span>"),
        );
    }
    let rail: Vec<f64> = s.stops.iter().map(|st| st.rail_mm).collect();
    let lo = rail.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = rail.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mean_step = if rail.len() > 1 {
        (hi - lo) / (rail.len() - 1) as f64
    } else {
        0.0
    };
    kv(
        out,
        tr!("stops"),
        &tr!(
            "{} stops, rail_mm {} to {} (travel {} mm, {} mm apart on average)",
            s.stops.len(),
            num(lo, 3),
            num(hi, 3),
            num(hi - lo, 3),
            num(mean_step, 3)
        ),
    );
    let revs: Vec<usize> = rows.iter().map(|r| r.revolutions).collect();
    let (rmin, rmax) = (
        revs.iter().copied().min().unwrap_or(0),
        revs.iter().copied().max().unwrap_or(0),
    );
    let valid: usize = s.stops.iter().map(|st| st.valid_count()).sum();
    kv(
        out,
        tr!("scans"),
        &if rmin == rmax {
            tr!("{rmin} revolution(s) per stop, {valid} valid returns")
        } else {
            tr!("{rmin} to {rmax} revolutions per stop, {valid} valid returns")
        },
    );
    kv(
        out,
        tr!("sphere radius"),
        &match s.sphere_radius_mm {
            Some(r) => tr!("{} mm (stated in the session)", num(r, 3)),
            None => tr!("<span class=\"muted\">not stated in the session</span>").to_owned(),
        },
    );
    kv(
        out,
        tr!("rail toward"),
        &tr!(
            "{} (increasing rail_mm moves the lidar toward its own {} side: the sign of v<sub>z</sub>, which scans of a sphere cannot tell)",
            s.rail_toward.as_str(),
            s.rail_toward.as_str()
        ),
    );
    if let Some(n) = &s.notes {
        kv(out, tr!("session notes"), &escape_html(n));
    }
    if let Some(serde_json::Value::String(n)) = input.calibration.extra.get("notes") {
        kv(out, tr!("calibration notes"), &escape_html(n));
    }
    kv(
        out,
        tr!("conventions"),
        tr!(
            "Lidar frame: x = the scan's 0° direction, y = 90°, z = x × y; a return at angle θ \
         (counter-clockwise seen from +z) and range ρ is (ρ cos θ, ρ sin θ, 0). \
         d<sub>k</sub> = rail_mm[k] − rail_mm[0]; a fixed point satisfies \
         P(0) = P(k) + d<sub>k</sub> v, v the unit direction in which the lidar travels as \
         rail_mm increases. Results are in the frame of stop 0. Units: mm and degrees."
        ),
    );
    out.push_str("</table>\n");
}

fn results_section(out: &mut String, input: &ReportInput<'_>, rows: &[StopRow<'_>]) {
    let c = input.calibration;
    out.push_str(tr!(
        "<h2 id=\"results\">Results</h2>\n<table class=\"kv\">\n"
    ));
    let method = match c.method {
        Method::Joint => tr!(
            "joint maximum-likelihood ({} radius)",
            if c.radius_estimated {
                tr!("estimated")
            } else {
                tr!("known")
            }
        ),
        Method::Paper => tr!("paper (Liu et al. 2025, eq. 3-11)").to_owned(),
    };
    kv(out, tr!("method"), &method);
    kv(out, tr!("direction v"), &vec3(c.direction, 6));
    let caveat = match c.method {
        Method::Joint => "",
        Method::Paper => {
            tr!(" <span class=\"muted\">(local fit only: excludes the paper method's bias)</span>")
        }
    };
    kv(
        out,
        tr!("uncertainty (1σ cone)"),
        &format!("{}°{caveat}", num(c.direction_uncertainty_deg, 4)),
    );
    if let Some(t) = &c.time_offset {
        kv(
            out,
            tr!("time offset τ"),
            &time_offset_html(t, input.session),
        );
    }
    kv(
        out,
        tr!("angle from scan normal"),
        &format!("{}°", num(c.angle_from_scan_normal_deg, 4)),
    );
    kv(
        out,
        tr!("sphere centre"),
        &tr!("{} mm (frame of stop 0)", vec3(c.sphere_center_mm, 3)),
    );
    let radius = match (c.radius_estimated, input.radius_sigma_mm) {
        (true, Some(s)) => tr!(
            "{} ± {} mm (estimated)",
            num(c.sphere_radius_mm, 3),
            num(s, 3)
        ),
        (true, None) => tr!("{} mm (estimated)", num(c.sphere_radius_mm, 3)),
        (false, _) => tr!("{} mm (known)", num(c.sphere_radius_mm, 3)),
    };
    kv(out, tr!("sphere radius"), &radius);
    kv(
        out,
        tr!("E (eq. 11)"),
        &tr!(
            "{} mm (mean |residual|); RMS residual {} mm",
            num(c.mean_abs_residual_mm, 4),
            num(c.rms_residual_mm, 4)
        ),
    );
    // E and RMS over the residuals given, to show the calibration fits this session.
    let (mut n, mut sum_abs, mut sum_sq) = (0usize, 0.0, 0.0);
    for r in rows.iter().filter(|r| r.used).filter_map(|r| r.residual) {
        n += r.points;
        sum_abs += r.mean_abs_mm * r.points as f64;
        sum_sq += r.rms_mm * r.rms_mm * r.points as f64;
    }
    if n > 0 {
        kv(
            out,
            tr!("on this session"),
            &tr!(
                "E {} mm, RMS {} mm over {n} sphere points of the stops used",
                num(sum_abs / n as f64, 4),
                num((sum_sq / n as f64).sqrt(), 4)
            ),
        );
    }
    if let (Some(first), Some(last)) = (c.iterations.first(), c.iterations.last()) {
        kv(
            out,
            tr!("iterations"),
            &format!(
                "{} (v<sub>0</sub> = {}, E<sub>0</sub> = {} mm → E<sub>{}</sub> = {} mm)",
                c.iterations.len().saturating_sub(1),
                vec3(first.direction, 4),
                num(first.mean_abs_residual_mm, 4),
                last.m,
                num(last.mean_abs_residual_mm, 4)
            ),
        );
    }
    kv(
        out,
        tr!("used"),
        &tr!(
            "{} points in {} of {} stops",
            c.points_used,
            c.stops_used,
            input.session.stops.len()
        ),
    );
    out.push_str("</table>\n");
}

fn charts_section(out: &mut String, input: &ReportInput<'_>, rows: &[StopRow<'_>]) {
    out.push_str(tr!("<h2 id=\"charts\">Convergence and residuals</h2>\n"));
    // (1) The error curve, the paper's Fig. 4.
    let curves: Vec<(&str, &[IterationRecord])> = input
        .iterations
        .iter()
        .filter(|(_, recs)| !recs.is_empty())
        .copied()
        .collect();
    if curves.is_empty() {
        out.push_str(tr!("<p class=\"muted\">No error curve was recorded.</p>\n"));
    } else {
        let all = curves.iter().flat_map(|(_, recs)| recs.iter());
        let (mut m_max, mut e_lo, mut e_hi) = (0usize, f64::INFINITY, f64::NEG_INFINITY);
        for r in all {
            m_max = m_max.max(r.m);
            if r.mean_abs_residual_mm.is_finite() {
                e_lo = e_lo.min(r.mean_abs_residual_mm);
                e_hi = e_hi.max(r.mean_abs_residual_mm);
            }
        }
        let mut chart = Chart::new(
            tr!("Error E_m against iteration m"),
            Axis::new(0.0, m_max as f64, 10, true, false),
            Axis::new(e_lo, e_hi, 5, false, false),
            tr!("iteration m"),
            "E_m (mm)",
        );
        let mut legend = Vec::new();
        for (k, (label, recs)) in curves.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let pts: Vec<(f64, f64)> = recs
                .iter()
                .filter(|r| r.mean_abs_residual_mm.is_finite())
                .map(|r| (r.m as f64, r.mean_abs_residual_mm))
                .collect();
            chart.line(&pts, colour, &|i| {
                let (m, e) = pts.get(i).copied().unwrap_or((f64::NAN, f64::NAN));
                format!("{label}: E_{m} = {e:.4} mm")
            });
            legend.push(((*label).to_owned(), colour, Swatch::Line));
        }
        chart.legend(&legend);
        figure(
            out,
            "fig-iterations",
            &chart.finish(),
            tr!(
                "The error E<sub>m</sub> (eq. 11, the mean distance of the points from the sphere) \
             at each iteration m, as in the paper's Fig. 4: a curve that flattens has converged."
            ),
        );
    }
    // (2) RMS residual per stop.
    let with_residual: Vec<&StopRow<'_>> = rows.iter().filter(|r| r.residual.is_some()).collect();
    if with_residual.is_empty() {
        out.push_str(tr!("<p class=\"muted\">No per-stop residuals.</p>\n"));
        return;
    }
    let last = rows.len().saturating_sub(1) as f64;
    let rms_hi = with_residual
        .iter()
        .filter_map(|r| r.residual.map(|s| s.rms_mm))
        .fold(input.calibration.rms_residual_mm.max(0.0), f64::max);
    let x_axis = Axis::new(0.0, last, 12, true, false);
    let mut chart = Chart::new(
        tr!("RMS residual per stop"),
        Axis {
            min: -0.5,
            max: last + 0.5,
            ..x_axis
        },
        Axis::new(0.0, rms_hi, 5, false, true),
        tr!("stop index"),
        tr!("RMS residual (mm)"),
    );
    for r in &with_residual {
        if let Some(s) = r.residual {
            let colour = if r.used { COLOURS[0] } else { EXCLUDED };
            let tip = tr!(
                "stop {} ({}): RMS {:.3} mm, max {:.3} mm, {} points",
                r.index,
                if r.used { tr!("used") } else { tr!("excluded") },
                s.rms_mm,
                s.max_abs_mm,
                s.points
            );
            chart.bar(r.index as f64, 0.8, s.rms_mm, colour, &tip);
        }
    }
    let mut legend = vec![(tr!("used").to_owned(), COLOURS[0], Swatch::Square)];
    if with_residual.iter().any(|r| !r.used) {
        legend.push((tr!("excluded").to_owned(), EXCLUDED, Swatch::Square));
    }
    if input.calibration.rms_residual_mm.is_finite() {
        chart.hline(input.calibration.rms_residual_mm, "#333", true);
        legend.push((
            tr!("overall RMS {:.3} mm", input.calibration.rms_residual_mm),
            "#333",
            Swatch::Dashed,
        ));
    }
    chart.legend(&legend);
    figure(
        out,
        "fig-residuals",
        &chart.finish(),
        tr!(
            "The RMS distance of each stop's sphere points from the calibrated sphere (excluded \
         stops grey, stops without a bar have no sphere points; the dashed line is the overall \
         RMS): a stop far above the rest holds outliers or a disturbed scan."
        ),
    );
    // (3) Fitted circle radius against the slice the solved sphere predicts.
    let deltas: Vec<(&StopRow<'_>, f64)> = rows
        .iter()
        .filter_map(|r| {
            let s = r.residual?;
            let fitted = r.circle_radius_mm?;
            (s.circle_radius_mm > 0.0 && fitted.is_finite())
                .then_some((r, fitted - s.circle_radius_mm))
        })
        .collect();
    if deltas.len() >= 2 {
        let lo = deltas.iter().map(|d| d.1).fold(f64::INFINITY, f64::min);
        let hi = deltas.iter().map(|d| d.1).fold(f64::NEG_INFINITY, f64::max);
        let t_lo = deltas
            .iter()
            .map(|d| d.0.travel_mm)
            .fold(f64::INFINITY, f64::min);
        let t_hi = deltas
            .iter()
            .map(|d| d.0.travel_mm)
            .fold(f64::NEG_INFINITY, f64::max);
        let mut chart = Chart::new(
            tr!("Fitted circle radius minus predicted slice radius"),
            Axis::new(t_lo, t_hi, 8, false, false),
            Axis::new(lo, hi, 5, false, true),
            tr!("rail travel d_k (mm)"),
            tr!("r_k fitted − predicted (mm)"),
        );
        chart.hline(0.0, "#444", false);
        let used: Vec<f64> = deltas.iter().filter(|d| d.0.used).map(|d| d.1).collect();
        let mut legend = vec![(tr!("stop").to_owned(), COLOURS[1], Swatch::Dot)];
        if !used.is_empty() {
            let mean = used.iter().sum::<f64>() / used.len() as f64;
            chart.hline(mean, COLOURS[1], true);
            legend.push((tr!("mean {mean:+.3} mm"), COLOURS[1], Swatch::Dashed));
        }
        if deltas.iter().any(|d| !d.0.used) {
            legend.push((tr!("excluded").to_owned(), EXCLUDED, Swatch::Dot));
        }
        chart.legend(&legend);
        for (r, d) in &deltas {
            let colour = if r.used { COLOURS[1] } else { EXCLUDED };
            let tip = tr!(
                "stop {}: fitted {:.3} mm, predicted {:.3} mm, h {:.3} mm",
                r.index,
                r.circle_radius_mm.unwrap_or(f64::NAN),
                r.residual.map_or(f64::NAN, |s| s.circle_radius_mm),
                r.residual.map_or(f64::NAN, |s| s.h_mm)
            );
            chart.point(r.travel_mm, *d, colour, r.used, &tip);
        }
        figure(
            out,
            "fig-radii",
            &chart.finish(),
            tr!(
                "Each stop's fitted circle radius minus the radius √(r² − h<sub>k</sub>²) of the \
             calibrated sphere's slice by that scan plane, against the rail travel (dashed: \
             the mean over the stops used): an offset shared by all stops points to a range \
             bias or a wrong ball radius, a trend along the travel to a wrong rail scale."
            ),
        );
    }
}

fn stops_section(out: &mut String, rows: &[StopRow<'_>], used: usize) {
    out.push_str(&tr!("<h2 id=\"stops\">Stops used and excluded</h2>\n<p>{used} of {} stops used; h<sub>k</sub> is the signed distance of the sphere centre from the stop's scan plane, r<sub>k</sub> the circle fitted to its sphere points and its arc seen from the centre.</p>\n",
        rows.len()
    ));
    out.push_str(
        tr!("<table class=\"stops\">\n<thead><tr><th>stop</th><th>rail_mm</th><th>d_k mm</th>\
         <th>sphere points</th><th>r_k mm</th><th>arc °</th><th>h_k mm</th>\
         <th>predicted r mm</th><th>RMS mm</th><th>max mm</th><th>used</th><th>note</th></tr></thead>\n<tbody>\n"),
    );
    for r in rows {
        let opt = |x: Option<f64>, d: usize| x.map_or("-".to_owned(), |x| num(x, d));
        let res = r.residual;
        out.push_str(&format!(
            "<tr{} id=\"stop-{}\"><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
             <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
             <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td>{}</td><td>{}</td></tr>\n",
            if r.used { "" } else { " class=\"excluded\"" },
            r.index,
            r.index,
            num(r.rail_mm, 3),
            num(r.travel_mm, 3),
            r.sphere_points.map_or("-".to_owned(), |p| p.to_string()),
            opt(r.circle_radius_mm, 3),
            opt(r.arc_deg, 1),
            opt(res.map(|s| s.h_mm), 3),
            opt(res.map(|s| s.circle_radius_mm), 3),
            opt(res.map(|s| s.rms_mm), 3),
            opt(res.map(|s| s.max_abs_mm), 3),
            if r.used { tr!("yes") } else { tr!("excluded") },
            r.note.as_deref().map(escape_html).unwrap_or_default()
        ));
    }
    out.push_str("</tbody>\n</table>\n");
}

fn verdict_html(v: Option<Verdict>) -> String {
    match v {
        Some(v) => format!("<span class=\"{}\">{}</span>", v.as_str(), v.label()),
        None => "<span class=\"na\">n/a</span>".to_owned(),
    }
}

fn diagnostics_section(out: &mut String, d: &Diagnostics) {
    out.push_str(tr!(
        "<h2 id=\"diagnostics\">Diagnostics</h2>\n<p>The session checked against the model the \
         solver assumed (a straight rail reporting true positions, an unbiased lidar, a ball of \
         the stated radius) and the stability of v: a check is ok below 3σ of evidence, fails \
         from 5σ when the effect is large enough to matter, and warns in between.</p>\n"
    ));
    out.push_str(tr!(
        "<table class=\"diagnostics\">\n<thead><tr><th>check</th><th>value</th><th>evidence</th>\
         <th>verdict</th><th>reason</th></tr></thead>\n<tbody>\n"
    ));
    for s in d.summaries() {
        out.push_str(&format!(
            "<tr><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td>{}</td><td>{}</td></tr>\n",
            escape_html(s.name),
            escape_html(&s.value),
            s.sigmas.map_or("-".to_owned(), |z| format!("{}σ", num(z, 1))),
            verdict_html(s.verdict),
            escape_html(&s.reason)
        ));
    }
    out.push_str(&tr!("</tbody>\n<tfoot><tr><th>overall</th><td></td><td></td><td>{}</td><td></td></tr></tfoot>\n</table>\n",
        verdict_html(Some(d.worst()))
    ));
}

fn validation_section(out: &mut String, v: &ValidationInput<'_>) {
    let m = v.measurement;
    let with_v = m.direction_sigma_deg > 0.0;
    let d = m.direction;
    out.push_str(&tr!("<h2 id=\"validation\">Validation</h2>\n<p>The known object of <code>{}</code> ({} returns) \
         assembled with v = {}{} and measured (the paper's section 2.2): {} planes, n·p = d in the \
         frame of stop 0 with n out of the scanned side. Uncertainties are 1σ: the plane fits and \
         the cone of v in quadrature.</p>\n",
        escape_html(v.source),
        m.points,
        vec3([d.x, d.y, d.z], 6),
        if with_v {
            format!(" ± {}°", num(m.direction_sigma_deg, 4))
        } else {
            tr!(" (its uncertainty not included)").to_owned()
        },
        m.planes.len()
    ));
    out.push_str(
        tr!("<table class=\"planes\">\n<thead><tr><th>plane</th><th>normal</th><th>offset mm</th>\
         <th>inliers</th><th>RMS mm</th><th>σ normal °</th><th>σ offset mm</th></tr></thead>\n<tbody>\n"),
    );
    for (i, p) in m.planes.iter().enumerate() {
        out.push_str(&format!(
            "<tr><td class=\"n\">{i}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
             <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>\n",
            vec3([p.normal.x, p.normal.y, p.normal.z], 5),
            num(p.offset_mm, 3),
            p.inliers.len(),
            num(p.rms_mm, 3),
            num(p.covariance.normal_sigma_deg(), 4),
            num(p.offset_sigma_mm(), 4)
        ));
    }
    out.push_str("</tbody>\n</table>\n");
    if !m.pairs.is_empty() {
        out.push_str(&tr!("<table class=\"pairs\">\n<thead><tr><th>pair</th><th>angle between normals °</th>\
             <th>distance mm (planes within {PARALLEL_TOLERANCE_DEG}° of parallel)</th></tr></thead>\n<tbody>\n"
        ));
        for q in &m.pairs {
            let dist = match (q.distance_mm, q.distance_sigma_mm) {
                (Some(dmm), Some(s)) => with_sigma(dmm, &s, 3, with_v),
                _ => "-".to_owned(),
            };
            out.push_str(&format!(
                "<tr><td>{}–{}</td><td class=\"n\">{}</td><td class=\"n\">{dist}</td></tr>\n",
                q.a,
                q.b,
                with_sigma(q.angle_deg, &q.angle_sigma_deg, 3, with_v)
            ));
        }
        out.push_str("</tbody>\n</table>\n");
    }
    if !v.nominal.is_empty() {
        out.push_str(
            tr!("<table class=\"nominal\">\n<thead><tr><th>pair</th><th>quantity</th><th>nominal</th>\
             <th>tolerance</th><th>measured</th><th>deviation</th><th>verdict</th></tr></thead>\n<tbody>\n"),
        );
        for n in &v.nominal {
            let unit = n.kind.unit();
            let (measured, deviation, verdict) = match n.evaluate(m) {
                Some(o) => (
                    format!("{} ± {}{unit}", num(o.measured, 3), num(o.sigma, 3)),
                    format!("{:+.3}{unit}", o.deviation),
                    if o.pass {
                        tr!("<span class=\"ok\">PASS</span>")
                    } else {
                        tr!("<span class=\"fail\">FAIL</span>")
                    },
                ),
                None => {
                    let (a, b) = (n.a.min(n.b), n.a.max(n.b));
                    let found = m.pairs.iter().any(|p| p.a == a && p.b == b);
                    (
                        "-".to_owned(),
                        "-".to_owned(),
                        if found {
                            tr!("<span class=\"na\">n/a (not near-parallel)</span>")
                        } else {
                            tr!("<span class=\"na\">n/a (no such pair)</span>")
                        },
                    )
                }
            };
            out.push_str(&format!(
                "<tr><td>{}–{}</td><td>{}</td><td class=\"n\">{}{unit}</td><td class=\"n\">± {}{unit}</td>\
                 <td class=\"n\">{measured}</td><td class=\"n\">{deviation}</td><td>{verdict}</td></tr>\n",
                n.a,
                n.b,
                n.kind.as_str(),
                num(n.nominal, 3),
                num(n.tolerance, 3)
            ));
        }
        out.push_str("</tbody>\n</table>\n");
    }
}

/// The time offset with its σ, or that it was held and why, and what holding it at 0 costs
/// on this sweep (every return moves by ẋτ along v).
fn time_offset_html(t: &crate::model::TimeOffset, session: &Session) -> String {
    // The speed over ±SMOOTHING_S, so that report jitter does not count as speed.
    let w = crate::solver::continuous::SMOOTHING_S;
    let top_speed_mm_s = session.rail_track.as_ref().map_or(0.0, |track| {
        let x = |t: f64| track.sample(t).map_or(0.0, |s| s.rail_mm);
        track
            .t_s
            .iter()
            .map(|&t| ((x(t + w) - x(t - w)) / (2.0 * w)).abs())
            .fold(0.0, f64::max)
    });
    let ms = 1e3 * t.offset_s;
    match (t.estimated, t.uncertainty_s) {
        (true, Some(sigma)) => tr!(
            "{} ± {} ms (estimated, 1σ; &gt; 0: the rail's reports arrive late). Holding it at 0 \
             would move every return by speed × τ along v: up to {} mm at this sweep's top speed of {} mm/s, \
             in opposite directions forward and back, so a face not parallel to v is seen twice, \
             up to {} mm apart.",
            num(ms, 3),
            num(1e3 * sigma, 3),
            num(top_speed_mm_s * t.offset_s.abs(), 3),
            num(top_speed_mm_s, 1),
            num(2.0 * top_speed_mm_s * t.offset_s.abs(), 3)
        ),
        _ => tr!(
            "{} ms, held (not estimated): this sweep does not determine it (one pass at one \
             speed shifts every return equally, like the sphere centre). Holding it costs \
             nothing within such a sweep (the whole cloud moves by speed × τ along v, its shape \
             unchanged), but an object swept at another speed or direction is placed speed × τ off: \
             sweep forward and back, or change speed, to calibrate it.",
            num(ms, 3)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(
            escape_html("<script>alert(\"x\" & 'y')</script>"),
            "&lt;script&gt;alert(&quot;x&quot; &amp; &#39;y&#39;)&lt;/script&gt;"
        );
        assert_eq!(escape_html("plain 114 mm ±0.1°"), "plain 114 mm ±0.1°");
        assert_eq!(escape_html(""), "");
    }

    #[test]
    fn nominal_checks_parse() {
        let n: NominalCheck = "0-1:distance:220:0.5".parse().unwrap();
        assert_eq!(
            n,
            NominalCheck {
                a: 0,
                b: 1,
                kind: NominalKind::DistanceMm,
                nominal: 220.0,
                tolerance: 0.5
            }
        );
        let n: NominalCheck = "2-0:angle:90:0.2".parse().unwrap();
        assert_eq!((n.a, n.b, n.kind), (2, 0, NominalKind::AngleDeg));
        for bad in [
            "0-1:distance:220",
            "0:distance:220:1",
            "1-1:angle:90:1",
            "0-1:height:220:1",
            "0-1:angle:x:1",
            "0-1:angle:90:-1",
            "a-1:angle:90:1",
        ] {
            assert!(bad.parse::<NominalCheck>().is_err(), "{bad}");
        }
    }

    #[test]
    fn numbers_are_dashes_when_not_finite() {
        assert_eq!(num(f64::NAN, 3), "-");
        assert_eq!(num(1.23456, 3), "1.235");
        assert_eq!(vec3([0.0, -0.5, 1.0], 2), "[0.00, -0.50, 1.00]");
    }
}

//! The report's charts as inline SVG (no script, no external reference): axes with "nice"
//! ticks, line series with markers and a legend, bars, points. Every text that reaches the
//! SVG goes through [`super::escape_html`].

use super::escape_html as esc;

/// Chart size, px (the SVG scales to the page width with its `viewBox`).
const WIDTH: f64 = 720.0;
const HEIGHT: f64 = 300.0;
/// Plot-area margins, px.
const LEFT: f64 = 70.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 34.0;
const BOTTOM: f64 = 48.0;
/// Most ticks on an axis.
const MAX_TICKS: usize = 40;

/// Series colours (colour-blind safe, Okabe-Ito), then the colour of excluded data.
pub(crate) const COLOURS: [&str; 4] = ["#0072b2", "#d55e00", "#009e73", "#cc79a7"];
pub(crate) const EXCLUDED: &str = "#b0b0b0";

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Swatch {
    /// A solid line (a series).
    Line,
    /// A dashed line (a reference value).
    Dashed,
    /// A filled square (bars).
    Square,
    /// A dot (points).
    Dot,
}

/// One axis: its range and tick positions.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Axis {
    pub min: f64,
    pub max: f64,
    pub step: f64,
    pub ticks: Vec<f64>,
}

/// A step of 1, 2, 2.5 or 5 × 10ⁿ giving about `target` intervals over `range`.
fn nice_step(range: f64, target: usize) -> f64 {
    let raw = range / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let nice = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 2.5 {
        2.5
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

impl Axis {
    /// An axis covering [lo, hi] (with `zero`, 0 too) with about `target` ticks at round
    /// values; `integer` keeps the step a whole number. Degenerate or non-finite ranges are
    /// widened.
    pub(crate) fn new(lo: f64, hi: f64, target: usize, integer: bool, zero: bool) -> Axis {
        let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() && lo <= hi {
            (lo, hi)
        } else {
            (0.0, 1.0)
        };
        if zero {
            lo = lo.min(0.0);
            hi = hi.max(0.0);
        }
        if hi - lo <= f64::EPSILON * (lo.abs() + hi.abs()).max(1e-300) {
            let pad = if integer {
                1.0
            } else {
                (0.1 * lo.abs()).max(1e-3)
            };
            (lo, hi) = if zero && lo == 0.0 {
                (0.0, pad)
            } else {
                (lo - pad, hi + pad)
            };
        }
        let mut step = nice_step(hi - lo, target);
        if integer {
            step = step.max(1.0).round();
        }
        let min = (lo / step).floor() * step;
        let max = (hi / step).ceil() * step;
        let n = (((max - min) / step).round() as usize).min(MAX_TICKS);
        let ticks = (0..=n).map(|k| min + k as f64 * step).collect();
        Axis {
            min,
            max,
            step,
            ticks,
        }
    }

    /// Decimals that show every tick exactly.
    fn decimals(&self) -> usize {
        (0..6)
            .find(|&d| {
                let scaled = self.step * 10f64.powi(d as i32);
                (scaled - scaled.round()).abs() < 1e-6 * scaled.abs().max(1.0)
            })
            .unwrap_or(6)
    }

    /// A tick label.
    fn label(&self, x: f64) -> String {
        // Avoid "-0.00".
        let x = if x.abs() < 1e-9 * self.step { 0.0 } else { x };
        format!("{x:.*}", self.decimals())
    }

    /// Position of `x` along a span from `a` (at min) to `b` (at max), px.
    fn map(&self, x: f64, a: f64, b: f64) -> f64 {
        a + (x - self.min) / (self.max - self.min) * (b - a)
    }
}

/// A chart under construction: the frame, axes and labels, then the data.
pub(crate) struct Chart {
    svg: String,
    x: Axis,
    y: Axis,
}

impl Chart {
    /// A chart with these axes and labels; `title` is the SVG's accessible name.
    pub(crate) fn new(title: &str, x: Axis, y: Axis, x_label: &str, y_label: &str) -> Chart {
        let mut svg = format!(
            "<svg class=\"chart\" viewBox=\"0 0 {WIDTH} {HEIGHT}\" role=\"img\" aria-label=\"{t}\"><title>{t}</title>\n",
            t = esc(title)
        );
        let (x0, x1, y0, y1) = (LEFT, WIDTH - RIGHT, HEIGHT - BOTTOM, TOP);
        svg.push_str(&format!(
            "<rect x=\"{x0}\" y=\"{y1}\" width=\"{}\" height=\"{}\" fill=\"#fff\" stroke=\"#999\"/>\n",
            x1 - x0,
            y0 - y1
        ));
        let inside = |a: &Axis, t: f64| t >= a.min - 1e-9 * a.step && t <= a.max + 1e-9 * a.step;
        for &t in y.ticks.iter().filter(|&&t| inside(&y, t)) {
            let py = y.map(t, y0, y1);
            svg.push_str(&format!(
                "<line x1=\"{x0}\" y1=\"{py:.1}\" x2=\"{x1}\" y2=\"{py:.1}\" stroke=\"#e4e4e4\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" class=\"tick\">{}</text>\n",
                x0 - 6.0,
                py + 4.0,
                esc(&y.label(t))
            ));
        }
        for &t in x.ticks.iter().filter(|&&t| inside(&x, t)) {
            let px = x.map(t, x0, x1);
            svg.push_str(&format!(
                "<line x1=\"{px:.1}\" y1=\"{y0}\" x2=\"{px:.1}\" y2=\"{:.1}\" stroke=\"#999\"/>\
                 <text x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\" class=\"tick\">{}</text>\n",
                y0 + 5.0,
                y0 + 18.0,
                esc(&x.label(t))
            ));
        }
        svg.push_str(&format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" class=\"axis\">{}</text>\n",
            0.5 * (x0 + x1),
            HEIGHT - 8.0,
            esc(x_label)
        ));
        svg.push_str(&format!(
            "<text transform=\"translate(16 {:.1}) rotate(-90)\" text-anchor=\"middle\" class=\"axis\">{}</text>\n",
            0.5 * (y0 + y1),
            esc(y_label)
        ));
        Chart { svg, x, y }
    }

    fn px(&self, x: f64) -> f64 {
        self.x.map(x, LEFT, WIDTH - RIGHT)
    }

    fn py(&self, y: f64) -> f64 {
        self.y.map(y, HEIGHT - BOTTOM, TOP)
    }

    /// A polyline through `points` with a marker at each, `tip(i)` as each marker's hover
    /// text.
    pub(crate) fn line(
        &mut self,
        points: &[(f64, f64)],
        colour: &str,
        tip: &dyn Fn(usize) -> String,
    ) {
        let path: Vec<String> = points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", self.px(x), self.py(y)))
            .collect();
        self.svg.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\" points=\"{}\"/>\n",
            path.join(" ")
        ));
        for (i, &(x, y)) in points.iter().enumerate() {
            self.svg.push_str(&format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{colour}\"><title>{}</title></circle>\n",
                self.px(x),
                self.py(y),
                esc(&tip(i))
            ));
        }
    }

    /// A point marker, hollow when `filled` is false.
    pub(crate) fn point(&mut self, x: f64, y: f64, colour: &str, filled: bool, tip: &str) {
        let fill = if filled { colour } else { "#fff" };
        self.svg.push_str(&format!(
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"{fill}\" stroke=\"{colour}\" stroke-width=\"1.5\"><title>{}</title></circle>\n",
            self.px(x),
            self.py(y),
            esc(tip)
        ));
    }

    /// A bar centred on `x`, `width` data units wide, from 0 to `y`.
    pub(crate) fn bar(&mut self, x: f64, width: f64, y: f64, colour: &str, tip: &str) {
        let (xa, xb) = (self.px(x - 0.5 * width), self.px(x + 0.5 * width));
        let (ya, yb) = (self.py(y.max(0.0)), self.py(0.0));
        self.svg.push_str(&format!(
            "<rect x=\"{xa:.1}\" y=\"{ya:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{colour}\"><title>{}</title></rect>\n",
            (xb - xa).max(0.5),
            (yb - ya).max(0.0),
            esc(tip)
        ));
    }

    /// A dashed horizontal reference line at `y` across the plot (name it in the legend).
    pub(crate) fn hline(&mut self, y: f64, colour: &str, dashed: bool) {
        let py = self.py(y);
        self.svg.push_str(&format!(
            "<line x1=\"{LEFT}\" y1=\"{py:.1}\" x2=\"{}\" y2=\"{py:.1}\" stroke=\"{colour}\"{}/>\n",
            WIDTH - RIGHT,
            if dashed {
                " stroke-width=\"1.5\" stroke-dasharray=\"6 4\""
            } else {
                ""
            }
        ));
    }

    /// A legend in one row above the plot, right-aligned: (label, colour, swatch) entries.
    pub(crate) fn legend(&mut self, entries: &[(String, &str, Swatch)]) {
        let widths: Vec<f64> = entries
            .iter()
            .map(|e| 30.0 + 6.8 * e.0.chars().count() as f64 + 16.0)
            .collect();
        let mut x = WIDTH - RIGHT - widths.iter().sum::<f64>();
        let cy = 0.5 * TOP;
        for ((label, colour, swatch), w) in entries.iter().zip(&widths) {
            match swatch {
                Swatch::Line | Swatch::Dashed => self.svg.push_str(&format!(
                    "<line x1=\"{:.1}\" y1=\"{cy:.1}\" x2=\"{:.1}\" y2=\"{cy:.1}\" stroke=\"{colour}\" stroke-width=\"2\"{}/>",
                    x + 2.0,
                    x + 24.0,
                    if *swatch == Swatch::Dashed {
                        " stroke-dasharray=\"6 4\""
                    } else {
                        ""
                    }
                )),
                Swatch::Square => self.svg.push_str(&format!(
                    "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"12\" height=\"12\" fill=\"{colour}\"/>",
                    x + 7.0,
                    cy - 6.0
                )),
                Swatch::Dot => self.svg.push_str(&format!(
                    "<circle cx=\"{:.1}\" cy=\"{cy:.1}\" r=\"3.5\" fill=\"{colour}\"/>",
                    x + 13.0
                )),
            }
            self.svg.push_str(&format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" class=\"legend\">{}</text>\n",
                x + 30.0,
                cy + 4.0,
                esc(label)
            ));
            x += w;
        }
    }

    /// The finished `<svg>` element.
    pub(crate) fn finish(mut self) -> String {
        self.svg.push_str("</svg>");
        self.svg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_ticks_are_round_and_cover_the_range() {
        let a = Axis::new(0.6454, 0.8265, 5, false, false);
        assert!(a.min <= 0.6454 && a.max >= 0.8265, "{a:?}");
        assert_eq!(a.step, 0.05);
        assert_eq!(a.label(a.ticks[0]), "0.60");
        let m = Axis::new(0.0, 20.0, 6, true, false);
        assert_eq!(m.step, 5.0);
        assert_eq!(m.ticks, vec![0.0, 5.0, 10.0, 15.0, 20.0]);
        assert_eq!(m.label(5.0), "5");
        let one = Axis::new(0.0, 0.0, 6, true, false);
        assert!(one.max > one.min && one.ticks.len() >= 2, "{one:?}");
        let flat = Axis::new(0.64, 0.64, 5, false, false);
        assert!(flat.min < 0.64 && flat.max > 0.64, "{flat:?}");
        let bad = Axis::new(f64::NAN, 1.0, 5, false, true);
        assert!(bad.min == 0.0 && bad.max >= 1.0, "{bad:?}");
        let zero = Axis::new(0.7, 1.2, 5, false, true);
        assert_eq!(zero.min, 0.0);
        assert!(zero.ticks.len() <= MAX_TICKS + 1);
        assert_eq!(Axis::new(-0.3, 0.2, 5, false, false).label(0.0), "0.0");
    }
}

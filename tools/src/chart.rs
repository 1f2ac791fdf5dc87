//! Line charts — loss curves, predictions against targets — drawn into an [`RgbImage`], ready to
//! be saved as PNG.
//!
//! Text uses the built-in mono fonts of `embedded-graphics`, so no font files are needed.

use std::convert::Infallible;

use embedded_graphics::mono_font::MonoTextStyle;
use embedded_graphics::mono_font::iso_8859_1::{FONT_6X10, FONT_7X13_BOLD};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::*;
use embedded_graphics::primitives::{Line, PrimitiveStyle, PrimitiveStyleBuilder, Rectangle};
use embedded_graphics::text::{Alignment, Baseline, Text, TextStyle, TextStyleBuilder};
use image::{Rgb, RgbImage, imageops};

/// One line of a chart.
pub struct Series<'a> {
    /// The name in the legend; a series with an empty label is left out of the legend.
    pub label: &'a str,
    /// The line colour, RGB.
    pub colour: [u8; 3],
    /// `(x, y)` points in drawing order. A non-finite point (or `y <= 0` on a log axis) is skipped
    /// and breaks the line.
    pub points: &'a [(f32, f32)],
}

/// A chart: title, axis labels, series.
pub struct Chart<'a> {
    /// The title, centred on top.
    pub title: &'a str,
    /// The label under the x axis.
    pub x_label: &'a str,
    /// The label above the y axis (top left; the fonts cannot be rotated).
    pub y_label: &'a str,
    /// The lines, drawn in order (later ones on top).
    pub series: &'a [Series<'a>],
    /// Plot `log10(y)` with ticks at powers of ten instead of `y`.
    pub log_y: bool,
}

const MARGIN: i32 = 8;
const CHAR_W: i32 = 6;
const GRID: Rgb888 = Rgb888::new(225, 225, 225);
const AXIS: Rgb888 = Rgb888::new(60, 60, 60);
const SMALL: MonoTextStyle<Rgb888> = MonoTextStyle::new(&FONT_6X10, Rgb888::BLACK);
const BOLD: MonoTextStyle<Rgb888> = MonoTextStyle::new(&FONT_7X13_BOLD, Rgb888::BLACK);
/// Text hanging below its point, centred.
const BELOW: TextStyle = anchor(Alignment::Center, Baseline::Top);
/// Text ending left of its point, centred vertically.
const LEFT_OF: TextStyle = anchor(Alignment::Right, Baseline::Middle);
/// Text hanging below and to the right of its point.
const RIGHT_OF: TextStyle = anchor(Alignment::Left, Baseline::Top);

/// Renders the chart into a white image of this size: axes with 4-6 "nice" numeric ticks on each
/// axis (labels formatted for the range, e.g. 0.001 vs 1200), light grid lines, the title on top,
/// axis labels, a legend box (colour swatch + label) in the top-right corner, each series as a
/// 2 px wide polyline clipped to the plot area. Non-finite points are skipped (they break the
/// line). Empty series or all-equal values pad the range instead of panicking. `log_y` plots
/// `log10(y)` for `y > 0` with ticks at powers of ten (as few as two when the data span less than
/// a decade). Any size works; the plot simply vanishes when the image is too small for it.
pub fn line_chart(chart: &Chart<'_>, width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::from_pixel(width, height, Rgb([255; 3]));
    let canvas = &mut Canvas(&mut img);
    let (xs, ys, area) = layout(chart, width, height);
    let (Point { x: left, y: top }, size) = (area.top_left, area.size);
    let (right, bottom) = (left + size.width as i32 - 1, top + size.height as i32 - 1);
    let ((x0, x1), (y0, y1)) = (xs.range(), ys.range());
    let px = |x: f64| left as f64 + (x - x0) / (x1 - x0) * (right - left) as f64;
    let py = |y: f64| bottom as f64 - (y - y0) / (y1 - y0) * (bottom - top) as f64;

    for (v, label) in &xs.ticks {
        let x = px(*v).round() as i32;
        rule(canvas, (x, top), (x, bottom), GRID);
        rule(canvas, (x, bottom), (x, bottom + 3), AXIS);
        text(canvas, label, Point::new(x, bottom + 5), SMALL, BELOW);
    }
    for (v, label) in &ys.ticks {
        let y = py(*v).round() as i32;
        rule(canvas, (left, y), (right, y), GRID);
        rule(canvas, (left - 3, y), (left, y), AXIS);
        text(canvas, label, Point::new(left - 5, y), SMALL, LEFT_OF);
    }
    rule(canvas, (left, top), (left, bottom), AXIS);
    rule(canvas, (left, bottom), (right, bottom), AXIS);

    // The axes span all the data, so only the stroke width can reach outside the plot area.
    let plot = &mut canvas.clipped(&area);
    for s in chart.series {
        let [r, g, b] = s.colour;
        let mut prev = None;
        for &(x, y) in s.points {
            let (x, y) = (px(f64::from(x)).round(), py(plot_y(y, chart.log_y)).round());
            let p = (x.is_finite() && y.is_finite()).then(|| Point::new(x as i32, y as i32));
            // A point after a gap is drawn as a dot, so a lone point still shows.
            if let Some(p) = p {
                let style = PrimitiveStyle::with_stroke(Rgb888::new(r, g, b), 2);
                draw(plot, &Line::new(prev.unwrap_or(p), p).into_styled(style));
            }
            prev = p;
        }
    }

    let entries: Vec<&Series> = chart
        .series
        .iter()
        .filter(|s| !s.label.is_empty())
        .collect();
    if let Some(longest) = entries.iter().map(|s| s.label.chars().count()).max() {
        let (w, h) = (28 + longest as i32 * CHAR_W, 6 + 12 * entries.len() as i32);
        let corner = Point::new(right - 6 - w, top + 6);
        let frame = PrimitiveStyleBuilder::new().fill_color(Rgb888::WHITE);
        let frame = frame.stroke_color(AXIS).stroke_width(1).build();
        let size = Size::new(w as u32, h as u32);
        draw(canvas, &Rectangle::new(corner, size).into_styled(frame));
        for (i, s) in entries.iter().enumerate() {
            let at = corner + Point::new(6, 4 + 12 * i as i32);
            let [r, g, b] = s.colour;
            let swatch = Rectangle::new(at + Point::new(0, 1), Size::new(12, 8));
            let fill = PrimitiveStyle::with_fill(Rgb888::new(r, g, b));
            draw(canvas, &swatch.into_styled(fill));
            text(canvas, s.label, at + Point::new(16, 0), SMALL, RIGHT_OF);
        }
    }

    let above = Point::new(width as i32 / 2, MARGIN);
    text(canvas, chart.title, above, BOLD, BELOW);
    let top_left = Point::new(MARGIN, MARGIN + 17);
    text(canvas, chart.y_label, top_left, SMALL, RIGHT_OF);
    let under = Point::new((left + right) / 2, bottom + 19);
    text(canvas, chart.x_label, under, SMALL, BELOW);
    img
}

/// Stacks images vertically on white, each left-aligned (width = widest). No images give a
/// 0 × 0 image.
pub fn stack(images: &[RgbImage]) -> RgbImage {
    let width = images.iter().map(RgbImage::width).max().unwrap_or(0);
    let height = images.iter().map(RgbImage::height).sum();
    let mut out = RgbImage::from_pixel(width, height, Rgb([255; 3]));
    let mut y = 0;
    for im in images {
        imageops::replace(&mut out, im, 0, y);
        y += i64::from(im.height());
    }
    out
}

/// One axis: its ticks in plot units (`log10` of the data on a log axis) with their labels,
/// ascending. The axis runs from the first tick to the last.
struct Axis {
    ticks: Vec<(f64, String)>,
}

impl Axis {
    fn range(&self) -> (f64, f64) {
        (self.ticks[0].0, self.ticks[self.ticks.len() - 1].0)
    }
}

/// A `y` value in plot units: NaN or -inf for `y <= 0` on a log axis, so it is skipped.
fn plot_y(y: f32, log: bool) -> f64 {
    if log {
        f64::from(y).log10()
    } else {
        f64::from(y)
    }
}

/// Both axes and the plot area, for `line_chart`.
fn layout(chart: &Chart<'_>, width: u32, height: u32) -> (Axis, Axis, Rectangle) {
    let points = chart.series.iter().flat_map(|s| s.points);
    let values = points.map(|&(x, y)| (f64::from(x), plot_y(y, chart.log_y)));
    let values: Vec<_> = values
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let xs = linear_axis(padded(values.iter().map(|p| p.0)));
    let y_range = padded(values.iter().map(|p| p.1));
    let ys = if chart.log_y {
        log_axis(y_range)
    } else {
        linear_axis(y_range)
    };
    let widest = |a: &Axis| a.ticks.iter().map(|t| t.1.len()).max().unwrap_or(0) as i32 * CHAR_W;
    let left = MARGIN + (widest(&ys) + 6).max(widest(&xs) / 2);
    let right = width as i32 - MARGIN - widest(&xs) / 2;
    let (top, bottom) = (MARGIN + 33, height as i32 - MARGIN - 29);
    let area = Rectangle::with_corners(Point::new(left, top), Point::new(right, bottom));
    (xs, ys, area)
}

/// The range of the values, widened around a single value, and `(0, 1)` without values.
fn padded(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if lo > hi {
        (0.0, 1.0)
    } else if hi - lo <= 1e-6 * lo.abs().max(hi.abs()) {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - pad, hi + pad)
    } else {
        (lo, hi)
    }
}

/// Ticks at multiples of a 1, 2, 2.5 or 5 × 10ᵏ step from below `lo` to above `hi`, the step
/// chosen for a tick count closest to 5 (4 to 6 in practice) and then for the tightest axis.
fn linear_axis((lo, hi): (f64, f64)) -> Axis {
    let k = (hi - lo).log10().floor() as i32;
    let count = |s: f64| ((hi / s - 1e-9).ceil() - (lo / s + 1e-9).floor()) as i64 + 1;
    let steps = [k, k - 1].map(|k| [5.0, 2.5, 2.0, 1.0].map(|m| m * 10f64.powi(k)));
    // Closest to five ticks, then the tightest axis.
    let fit = |s: f64| ((count(s) - 5).abs(), (count(s) - 1) as f64 * s);
    let best = |a: &f64, b: &f64| {
        let (a, b) = (fit(*a), fit(*b));
        a.0.cmp(&b.0).then(a.1.total_cmp(&b.1))
    };
    let step = steps.into_iter().flatten().min_by(best).unwrap_or(1.0);
    let first = (lo / step + 1e-9).floor();
    let snap = |v: f64| if v.abs() < step * 1e-6 { 0.0 } else { v };
    let values: Vec<f64> = (0..count(step))
        .map(|i| snap((first + i as f64) * step))
        .collect();
    let decimals = (0..12).find(|&d| {
        let s = step * 10f64.powi(d);
        (s - s.round()).abs() < 1e-6 * s
    });
    let biggest = values.iter().fold(0f64, |m, v| m.max(v.abs()));
    let label = |v: f64| match decimals {
        Some(d) if d <= 4 && biggest < 1e7 => format!("{:.*}", d as usize, v),
        _ => {
            // As many mantissa digits as the step needs at the largest tick: 2.5e-7 steps up to
            // 1e-6 need two ("1.00e-6", "1.25e-6").
            let exp = step.log10().floor();
            let half = (step / 10f64.powf(exp) - 2.5).abs() < 1e-6;
            let digits = biggest.log10().floor() - exp + if half { 1.0 } else { 0.0 };
            format!("{:.*e}", digits.max(0.0) as usize, v)
        }
    };
    let ticks = values.into_iter().map(|v| (v, label(v)));
    Axis {
        ticks: ticks.collect(),
    }
}

/// Ticks at powers of ten from below `lo` to above `hi`, every decade or every few decades so
/// there are at most six.
fn log_axis((lo, hi): (f64, f64)) -> Axis {
    let e0 = lo.floor() as i32;
    let e1 = (hi.ceil() as i32).max(e0 + 1);
    let step = (e1 - e0 + 4) / 5;
    let e0 = e0.div_euclid(step) * step;
    let e1 = (e1 + step - 1).div_euclid(step) * step;
    let label = |e: i32| match e {
        -3..=4 => format!("{}", 10f64.powi(e)),
        _ => format!("1e{e}"),
    };
    let ticks = (e0..=e1)
        .step_by(step as usize)
        .map(|e| (f64::from(e), label(e)));
    Axis {
        ticks: ticks.collect(),
    }
}

/// Writes lines of text at the top-left corner of `img` (the first line bold), in `colour`.
pub fn caption(img: &mut RgbImage, lines: &[&str], colour: [u8; 3]) {
    let mut canvas = Canvas(img);
    let c = Rgb888::new(colour[0], colour[1], colour[2]);
    let mut y = 6;
    for (i, line) in lines.iter().enumerate() {
        let (font, step) = if i == 0 {
            (MonoTextStyle::new(&FONT_7X13_BOLD, c), 16)
        } else {
            (MonoTextStyle::new(&FONT_6X10, c), 13)
        };
        text(
            &mut canvas,
            line,
            Point::new(8, y),
            font,
            anchor(Alignment::Left, Baseline::Top),
        );
        y += step;
    }
}

/// An [`RgbImage`] as an embedded-graphics target; pixels outside the image are dropped.
struct Canvas<'a>(&'a mut RgbImage);

impl OriginDimensions for Canvas<'_> {
    fn size(&self) -> Size {
        Size::new(self.0.width(), self.0.height())
    }
}

impl DrawTarget for Canvas<'_> {
    type Color = Rgb888;
    type Error = Infallible;

    fn draw_iter<I>(&mut self, pixels: I) -> Result<(), Infallible>
    where
        I: IntoIterator<Item = Pixel<Rgb888>>,
    {
        for Pixel(p, c) in pixels {
            if let (Ok(x), Ok(y)) = (u32::try_from(p.x), u32::try_from(p.y))
                && let Some(px) = self.0.get_pixel_mut_checked(x, y)
            {
                *px = Rgb([c.r(), c.g(), c.b()]);
            }
        }
        Ok(())
    }
}

fn draw<T, D>(target: &mut T, item: &D)
where
    T: DrawTarget<Color = Rgb888, Error = Infallible>,
    D: Drawable<Color = Rgb888>,
{
    let Ok(_) = item.draw(target);
}

/// A 1 px line from `a` to `b`.
fn rule(canvas: &mut Canvas, a: (i32, i32), b: (i32, i32), colour: Rgb888) {
    let (a, b) = (Point::new(a.0, a.1), Point::new(b.0, b.1));
    draw(
        canvas,
        &Line::new(a, b).into_styled(PrimitiveStyle::with_stroke(colour, 1)),
    );
}

fn text(canvas: &mut Canvas, s: &str, at: Point, font: MonoTextStyle<Rgb888>, how: TextStyle) {
    draw(canvas, &Text::with_text_style(s, at, font, how));
}

const fn anchor(alignment: Alignment, baseline: Baseline) -> TextStyle {
    TextStyleBuilder::new()
        .alignment(alignment)
        .baseline(baseline)
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: [u8; 3] = [220, 30, 30];

    /// A 320 × 200 chart of one red series, and where its plot area is.
    fn render(label: &str, points: &[(f32, f32)], log_y: bool) -> (RgbImage, Rectangle) {
        let series = [Series {
            label,
            colour: RED,
            points,
        }];
        let c = Chart {
            title: "loss",
            x_label: "epoch",
            y_label: "mse",
            series: &series,
            log_y,
        };
        (line_chart(&c, 320, 200), layout(&c, 320, 200).2)
    }

    fn red_pixels(img: &RgbImage) -> Vec<Point> {
        let red = img.enumerate_pixels().filter(|p| p.2.0 == RED);
        red.map(|p| Point::new(p.0 as i32, p.1 as i32)).collect()
    }

    #[test]
    fn series_stays_inside_the_plot_area() {
        // Lines both ways along the four edges: the 2 px stroke must not spill.
        let (a, b, c, d) = ((0.0, 0.0), (4.0, 0.0), (4.0, 1.0), (0.0, 1.0));
        let (img, area) = render("", &[a, b, c, d, a, d, c, b, a], false);
        let red = red_pixels(&img);
        assert!(red.len() > 600, "{} red pixels", red.len());
        assert!(red.iter().all(|&p| area.contains(p)), "{area:?}");
    }

    #[test]
    fn legend_shows_the_swatch_top_right() {
        let red = red_pixels(&render("train", &[], false).0);
        assert_eq!(red.len(), 12 * 8);
        assert!(red.iter().all(|p| p.x > 240 && p.y < 80), "{red:?}");
    }

    #[test]
    fn non_finite_points_break_the_line() {
        let count = |y| red_pixels(&render("", &[(0.0, 0.0), (1.0, y), (2.0, 0.0)], false).0).len();
        // Only the two end dots are left.
        assert!(count(f32::NAN) < 10 && count(1.0) > 100);
    }

    #[test]
    fn degenerate_data_does_not_panic() {
        let flat = [(1.0, 5.0), (1.0, 5.0)];
        let log = [
            (0.0, 0.0),
            (1.0, 10.0),
            (2.0, 100.0),
            (3.0, -1.0),
            (4.0, 1e3),
        ];
        let odd: [&[(f32, f32)]; 4] = [&[], &flat, &log, &[(f32::INFINITY, f32::NAN)]];
        for points in odd {
            for log_y in [false, true] {
                let series = [Series {
                    label: "a",
                    colour: RED,
                    points,
                }];
                let c = Chart {
                    title: "",
                    x_label: "",
                    y_label: "",
                    series: &series,
                    log_y,
                };
                for (w, h) in [(320, 200), (10, 10), (0, 0)] {
                    assert_eq!(line_chart(&c, w, h).dimensions(), (w, h));
                }
            }
        }
        // The zero and the negative value are skipped, the rest is drawn.
        assert!(red_pixels(&render("", &log, true).0).len() > 100);
    }

    fn labels(axis: Axis) -> Vec<String> {
        axis.ticks.into_iter().map(|t| t.1).collect()
    }

    #[test]
    fn linear_ticks_are_nice_and_four_to_six() {
        let mut lo = -3.7f64;
        for i in 0..2000 {
            let hi = lo + 10f64.powf(i as f64 % 97.0 / 97.0 * 12.0 - 6.0);
            let axis = linear_axis((lo, hi));
            assert!(
                (4..=6).contains(&axis.ticks.len()),
                "{lo} {hi}: {:?}",
                axis.ticks
            );
            let ((a, b), slack) = (axis.range(), (hi - lo) * 1e-6);
            assert!(
                a <= lo + slack && b >= hi - slack,
                "{lo} {hi}: {:?}",
                axis.ticks
            );
            lo = (lo * 7.3 + 1.9) % 50.0;
        }
        let ticks = |lo, hi| labels(linear_axis((lo, hi)));
        assert_eq!(
            ticks(0.0, 1200.0),
            ["0", "250", "500", "750", "1000", "1250"]
        );
        assert_eq!(ticks(0.0, 59.0), ["0", "20", "40", "60"]);
        assert_eq!(
            ticks(0.001, 0.0042),
            ["0.001", "0.002", "0.003", "0.004", "0.005"]
        );
        assert_eq!(
            ticks(-0.9, 0.1),
            ["-1.00", "-0.75", "-0.50", "-0.25", "0.00", "0.25"]
        );
        assert_eq!(ticks(0.0, 0.9), ["0.00", "0.25", "0.50", "0.75", "1.00"]);
        assert_eq!(ticks(0.0, 4e-7), ["0e0", "1e-7", "2e-7", "3e-7", "4e-7"]);
        assert_eq!(
            ticks(1e7, 2e7),
            ["1.00e7", "1.25e7", "1.50e7", "1.75e7", "2.00e7"]
        );
    }

    #[test]
    fn log_ticks_are_powers_of_ten() {
        let ticks = |lo, hi| labels(log_axis((lo, hi)));
        assert_eq!(ticks(-2.5, 0.3), ["0.001", "0.01", "0.1", "1", "10"]);
        assert_eq!(ticks(-9.0, 3.0), ["1e-9", "1e-6", "0.001", "1", "1000"]);
        assert_eq!(ticks(0.2, 0.5), ["1", "10"]);
    }

    #[test]
    fn stack_is_as_wide_as_the_widest_and_as_tall_as_all() {
        let a = RgbImage::from_pixel(30, 10, Rgb(RED));
        let b = RgbImage::from_pixel(50, 20, Rgb([0, 0, 0]));
        let s = stack(&[a, b]);
        assert_eq!(s.dimensions(), (50, 30));
        assert_eq!(s.get_pixel(29, 9).0, RED);
        assert_eq!(s.get_pixel(30, 9).0, [255; 3]);
        assert_eq!(s.get_pixel(49, 29).0, [0; 3]);
        assert_eq!(stack(&[]).dimensions(), (0, 0));
    }
}

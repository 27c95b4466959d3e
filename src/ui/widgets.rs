//! Small labelled input widgets: every input has a visible label tied to it (screen
//! readers and the UI tests find it by that label) and a one-sentence tooltip.

use egui::{DragValue, Response, Ui};

/// A labelled number field; `speed` is the drag speed per pixel.
pub fn number(
    ui: &mut Ui,
    label: &str,
    value: &mut f64,
    suffix: &str,
    speed: f64,
    tip: &str,
) -> Response {
    let l = ui.label(label);
    ui.add(DragValue::new(value).speed(speed).suffix(suffix))
        .labelled_by(l.id)
        .on_hover_text(tip)
}

/// A labelled whole-number field within `range`.
pub fn count(
    ui: &mut Ui,
    label: &str,
    value: &mut usize,
    range: std::ops::RangeInclusive<usize>,
    tip: &str,
) -> Response {
    let l = ui.label(label);
    ui.add(DragValue::new(value).range(range))
        .labelled_by(l.id)
        .on_hover_text(tip)
}

/// A labelled one-line text field.
pub fn text(ui: &mut Ui, label: &str, value: &mut String, width: f32, tip: &str) -> Response {
    let l = ui.label(label);
    ui.add(egui::TextEdit::singleline(value).desired_width(width))
        .labelled_by(l.id)
        .on_hover_text(tip)
}

/// A labelled drop-down of `options` (value, name); true when the choice changed.
pub fn choice<T: PartialEq + Copy>(
    ui: &mut Ui,
    label: &str,
    value: &mut T,
    options: &[(T, &str)],
    tip: &str,
) -> bool {
    let before = *value;
    let selected = options
        .iter()
        .find(|(v, _)| *v == *value)
        .map_or("", |(_, n)| *n);
    let l = ui.label(label);
    egui::ComboBox::from_id_salt(label)
        .selected_text(selected)
        .show_ui(ui, |ui| {
            for (v, name) in options {
                ui.selectable_value(value, *v, *name);
            }
        })
        .response
        .labelled_by(l.id)
        .on_hover_text(tip);
    *value != before
}

/// `[x, y, z]` with `digits` decimals.
#[must_use]
pub fn vec3(v: &[f64; 3], digits: usize) -> String {
    format!("[{:.d$}, {:.d$}, {:.d$}]", v[0], v[1], v[2], d = digits)
}

/// Seconds as `1 min 05 s` / `12 s`.
#[must_use]
pub fn duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "–".into();
    }
    let s = s.round() as u64;
    if s >= 60 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{s} s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_naturally() {
        assert_eq!(duration(5.4), "5 s");
        assert_eq!(duration(65.0), "1 min 05 s");
        assert_eq!(duration(f64::NAN), "–");
        assert_eq!(vec3(&[1.0, -0.5, 0.25], 2), "[1.00, -0.50, 0.25]");
    }
}

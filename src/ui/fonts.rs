//! The workbench's fonts: egui's own, then a CJK font so that Chinese reads everywhere
//! (the Chinese interface, and Chinese in paths and notes in any language).
//!
//! egui's bundled fonts have no CJK glyphs. The system's CJK font is used when one is
//! found at a well-known place (Noto Sans CJK, Source Han Sans, WenQuanYi, Droid Sans
//! Fallback on Linux; Microsoft YaHei or SimHei on Windows; PingFang or Heiti on macOS);
//! behind it, always, comes `assets/fonts/railcal-cjk-subset.otf`, a subset of Noto Sans
//! CJK SC holding every character of the translation catalogue and the common hanzi
//! (made by `tools/subset-cjk-font.py`), so a bare machine reads correctly too.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use egui::{FontData, FontDefinitions, FontFamily};

/// The bundled CJK subset (SIL Open Font License 1.1: `assets/fonts/OFL.txt`).
pub const BUNDLED_CJK: &[u8] = include_bytes!("../../assets/fonts/railcal-cjk-subset.otf");

/// Where CJK fonts are usually installed, best first: the file and the face in it (the
/// Simplified Chinese one of a collection).
const SYSTEM_CJK_FONTS: &[(&str, u32)] = &[
    ("/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc", 2),
    ("/usr/share/fonts/noto-cjk/NotoSansCJK-Regular.ttc", 2),
    (
        "/usr/share/fonts/google-noto-cjk/NotoSansCJK-Regular.ttc",
        2,
    ),
    (
        "/usr/share/fonts/opentype/noto/NotoSansCJKsc-Regular.otf",
        0,
    ),
    (
        "/usr/share/fonts/adobe-source-han-sans/SourceHanSansCN-Regular.otf",
        0,
    ),
    ("/usr/share/fonts/truetype/wqy/wqy-microhei.ttc", 0),
    (
        "/usr/share/fonts/wenquanyi/wqy-microhei/wqy-microhei.ttc",
        0,
    ),
    ("/usr/share/fonts/truetype/wqy/wqy-zenhei.ttc", 0),
    (
        "/usr/share/fonts/truetype/droid/DroidSansFallbackFull.ttf",
        0,
    ),
    ("C:\\Windows\\Fonts\\msyh.ttc", 0),
    ("C:\\Windows\\Fonts\\simhei.ttf", 0),
    ("/System/Library/Fonts/PingFang.ttc", 0),
    ("/System/Library/Fonts/STHeiti Light.ttc", 0),
];

/// Where the CJK glyphs come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CjkFont {
    /// A system font (its file), with the bundled subset behind it.
    System(PathBuf),
    /// The bundled subset alone.
    Bundled,
}

/// The first installed system CJK font that reads as a font file: its path, bytes and face.
fn system_cjk_font() -> Option<(PathBuf, Vec<u8>, u32)> {
    SYSTEM_CJK_FONTS.iter().find_map(|&(path, face)| {
        let bytes = std::fs::read(Path::new(path)).ok()?;
        // A font file starts with a known tag; anything else is not used.
        let tag = bytes.get(..4)?;
        [b"ttcf", b"OTTO", b"true", &[0, 1, 0, 0]]
            .iter()
            .any(|t| tag == *t)
            .then(|| (PathBuf::from(path), bytes, face))
    })
}

/// egui's fonts with CJK fallbacks appended to both families: the system's font when
/// `use_system` and one is installed, then the bundled subset.
#[must_use]
pub fn definitions(use_system: bool) -> (FontDefinitions, CjkFont) {
    let mut defs = FontDefinitions::default();
    let mut names = Vec::new();
    let mut source = CjkFont::Bundled;
    if use_system && let Some((path, bytes, face)) = system_cjk_font() {
        defs.font_data.insert(
            "system-cjk".into(),
            Arc::new(FontData::from_blob(Arc::new(bytes), face)),
        );
        names.push("system-cjk".to_string());
        source = CjkFont::System(path);
    }
    defs.font_data.insert(
        "railcal-cjk".into(),
        Arc::new(FontData::from_static(BUNDLED_CJK)),
    );
    names.push("railcal-cjk".to_string());
    for family in [FontFamily::Proportional, FontFamily::Monospace] {
        defs.families
            .entry(family)
            .or_default()
            .extend(names.iter().cloned());
    }
    (defs, source)
}

/// Installs [`definitions`] into `ctx`; says which CJK font it uses.
pub fn install(ctx: &egui::Context, use_system: bool) -> CjkFont {
    let (defs, source) = definitions(use_system);
    ctx.set_fonts(defs);
    source
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every character of the catalogue, English and Chinese, is in the fonts of a bare
    /// machine (egui's own and the bundled subset), so no string shows a box.
    #[test]
    fn the_bundled_font_covers_the_catalogue() {
        let ctx = egui::Context::default();
        install(&ctx, false);
        // Fonts are loaded on the first frame.
        let mut output = ctx.run_ui(egui::RawInput::default(), |_| {});
        output.textures_delta.clear();
        let mut missing: Vec<char> = Vec::new();
        ctx.fonts_mut(|f| {
            for (en, zh) in crate::i18n::catalogue() {
                for c in en.chars().chain(zh.chars()) {
                    if !c.is_control()
                        && !missing.contains(&c)
                        && !f.has_glyph(&egui::FontId::proportional(14.0), c)
                    {
                        missing.push(c);
                    }
                }
            }
            for c in "桌面下载文档我的图片视频音乐".chars() {
                if !f.has_glyph(&egui::FontId::proportional(14.0), c) {
                    missing.push(c);
                }
            }
        });
        assert!(
            missing.is_empty(),
            "not in the fonts: {:?} (run tools/subset-cjk-font.py)",
            missing.iter().collect::<String>()
        );
    }

    #[test]
    fn without_system_fonts_the_bundled_subset_is_the_cjk_font() {
        let (defs, source) = definitions(false);
        assert_eq!(source, CjkFont::Bundled);
        let family = &defs.families[&FontFamily::Proportional];
        assert_eq!(family.last().map(String::as_str), Some("railcal-cjk"));
        assert!(defs.font_data.contains_key("railcal-cjk"));
    }
}

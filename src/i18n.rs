//! The interface's languages: English and Simplified Chinese.
//!
//! Every user-visible string of the workbench and the HTML report is written as
//! `tr!("English text")` (or `tr!("{n} stops", n = …)` with `format!`'s arguments). The
//! English is the key into one catalogue, `assets/i18n/zh-Hans.json`; the
//! [`tr!`](railcal_i18n_macro::tr) macro looks it up while compiling, so a string without
//! a translation, or a translation that drops or adds a placeholder, does not build.
//!
//! The language is chosen per thread ([`set_language`], [`with_language`]): the workbench
//! sets it at the start of every frame from its settings, a report worker for the report
//! it writes. Tests running side by side in one process therefore never see each other's
//! language. Numbers, units, file contents and the library's own error details (a JSON
//! path, a byte position, a device's reply) stay as they are in every language.

use std::cell::Cell;

use serde::{Deserialize, Serialize};

pub use railcal_i18n_macro::tr;

/// The catalogue the macro reads; included here so that editing it rebuilds the crate.
pub const CATALOGUE_JSON: &str = include_str!("../assets/i18n/zh-Hans.json");

/// An interface language.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Language {
    /// English, the catalogue's keys.
    #[default]
    #[serde(rename = "en")]
    English,
    /// Simplified Chinese (简体中文).
    #[serde(rename = "zh-Hans")]
    ZhHans,
}

impl Language {
    /// Every language, in the order menus list them.
    pub const ALL: [Language; 2] = [Language::English, Language::ZhHans];

    /// The BCP 47 tag: `en`, `zh-Hans`.
    #[must_use]
    pub fn code(self) -> &'static str {
        match self {
            Language::English => "en",
            Language::ZhHans => "zh-Hans",
        }
    }

    /// The language's name in itself, as a language menu shows it.
    #[must_use]
    pub fn native_name(self) -> &'static str {
        match self {
            Language::English => "English",
            Language::ZhHans => "简体中文",
        }
    }

    /// The language of a locale tag such as `zh-CN`, `zh_CN.UTF-8`, `zh-Hans-CN`,
    /// `en-US` or `C`: Chinese for `zh` (Simplified unless the tag says Traditional, for
    /// which Simplified is still the closer of the two), English otherwise. `None` for
    /// an empty tag.
    #[must_use]
    pub fn from_locale(tag: &str) -> Option<Language> {
        let tag = tag.trim();
        if tag.is_empty() {
            return None;
        }
        let primary = tag
            .split(['-', '_', '.', '@'])
            .next()
            .unwrap_or_default()
            .to_ascii_lowercase();
        Some(if primary == "zh" {
            Language::ZhHans
        } else {
            Language::English
        })
    }

    /// The language of a `--lang` argument or a settings value: a code or a locale tag.
    ///
    /// # Errors
    /// Not a language railcal has, with the ones it has.
    pub fn parse(s: &str) -> Result<Language, String> {
        let lower = s.trim().to_ascii_lowercase();
        match lower.as_str() {
            "en" | "english" => Ok(Language::English),
            "zh" | "zh-hans" | "zh-cn" | "zh_cn" | "chinese" | "简体中文" => {
                Ok(Language::ZhHans)
            }
            _ => Err(format!(
                "unknown language {s:?}: use one of {}",
                Language::ALL.map(Language::code).join(", ")
            )),
        }
    }
}

impl std::str::FromStr for Language {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Language::parse(s)
    }
}

/// The system's interface language (the user's locale; English when it names none).
#[must_use]
pub fn system_language() -> Language {
    sys_locale::get_locale()
        .and_then(|tag| Language::from_locale(&tag))
        .unwrap_or_default()
}

thread_local! {
    static CURRENT: Cell<Language> = const { Cell::new(Language::English) };
}

/// This thread's language, which `tr!` renders in.
#[must_use]
pub fn language() -> Language {
    CURRENT.with(Cell::get)
}

/// Sets this thread's language.
pub fn set_language(language: Language) {
    CURRENT.with(|c| c.set(language));
}

/// Runs `f` with this thread's language set to `language`, then restores the previous one.
pub fn with_language<R>(language: Language, f: impl FnOnce() -> R) -> R {
    struct Restore(Language);
    impl Drop for Restore {
        fn drop(&mut self) {
            set_language(self.0);
        }
    }
    let _restore = Restore(self::language());
    set_language(language);
    f()
}

/// Every translation in the catalogue (English, Simplified Chinese).
///
/// # Panics
/// Never on the shipped catalogue: the build has already parsed it.
#[must_use]
pub fn catalogue() -> Vec<(String, String)> {
    let map: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(CATALOGUE_JSON).expect("the tr! macro parsed the catalogue");
    map.into_iter()
        .map(|(en, zh)| (en, zh.as_str().unwrap_or_default().to_string()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locales_pick_the_language() {
        for tag in ["zh-CN", "zh_CN.UTF-8", "zh-Hans-CN", "zh", "ZH_cn", "zh-TW"] {
            assert_eq!(Language::from_locale(tag), Some(Language::ZhHans), "{tag}");
        }
        for tag in ["en-US", "C", "POSIX", "de_DE.UTF-8", "ja-JP"] {
            assert_eq!(Language::from_locale(tag), Some(Language::English), "{tag}");
        }
        assert_eq!(Language::from_locale(" "), None);
    }

    #[test]
    fn tr_renders_in_the_threads_language_and_with_language_restores_it() {
        set_language(Language::English);
        assert_eq!(tr!("Start capture"), "Start capture");
        let n = 3;
        let zh = with_language(Language::ZhHans, || tr!("{n} stops", n = n));
        assert!(zh.contains('3') && !zh.contains("stops"), "{zh}");
        assert_eq!(language(), Language::English);
        assert_eq!(tr!("{n} stops"), "3 stops");
        // Another thread starts in English whatever this one uses.
        set_language(Language::ZhHans);
        let other = std::thread::Builder::new()
            .name("i18n-test".into())
            .spawn(|| tr!("Start capture"))
            .unwrap()
            .join()
            .unwrap();
        assert_eq!(other, "Start capture");
        set_language(Language::English);
    }

    #[test]
    fn parse_takes_codes_and_names_and_names_the_choices_otherwise() {
        assert_eq!(Language::parse("zh-Hans"), Ok(Language::ZhHans));
        assert_eq!(Language::parse("EN"), Ok(Language::English));
        let e = Language::parse("fr").unwrap_err();
        assert!(e.contains("en, zh-Hans"), "{e}");
    }

    #[test]
    fn the_catalogue_has_no_empty_translation() {
        let all = catalogue();
        assert!(all.len() > 100);
        for (en, zh) in all {
            assert!(!zh.trim().is_empty(), "{en:?} has an empty translation");
        }
    }
}

//! `tr!`: railcal's user-visible strings, in English or Simplified Chinese.
//!
//! `tr!("Start capture")` is a `&'static str`; `tr!("{n} stops from {a:.1} mm", n = 3)`
//! takes `format!`'s arguments and is a `String`. The English text is the key: the macro
//! looks it up in `assets/i18n/zh-Hans.json` (a JSON object, English to Chinese) of the
//! crate being compiled, and expands to a `match` on `::railcal::i18n::language()` between
//! the two. A string with no translation, or a translation whose placeholders differ
//! from the English ones, is a compile error: a Chinese interface cannot miss a string.
//!
//! No `syn`: the input is a string literal and, optionally, a comma and `format!`'s
//! arguments, passed through untouched.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use proc_macro::{Delimiter, Group, Literal, Span, TokenStream, TokenTree};

/// The catalogue, relative to the compiled crate's manifest directory.
const CATALOGUE: &str = "assets/i18n/zh-Hans.json";

/// See the crate's documentation.
#[proc_macro]
pub fn tr(input: TokenStream) -> TokenStream {
    match expand(input) {
        Ok(ts) => ts,
        Err((span, message)) => compile_error(span, &message),
    }
}

fn expand(input: TokenStream) -> Result<TokenStream, (Span, String)> {
    let mut tokens = input.into_iter();
    let Some(TokenTree::Literal(english_lit)) = tokens.next() else {
        return Err((Span::call_site(), "tr! takes a string literal first".into()));
    };
    let span = english_lit.span();
    let english = unquote(&english_lit.to_string()).ok_or_else(|| {
        (
            span,
            "tr! takes a plain or raw string literal first".to_string(),
        )
    })?;
    let rest: TokenStream = tokens.collect();
    let has_args = !rest.is_empty();
    if has_args && !rest.to_string().trim_start().starts_with(',') {
        return Err((span, "tr!: a comma must follow the string".into()));
    }
    let catalogue = catalogue().map_err(|e| (span, e))?;
    let Some(chinese) = catalogue.get(&english) else {
        return Err((
            span,
            format!("tr!: no Simplified Chinese for {english:?} in {CATALOGUE}"),
        ));
    };
    let (en_places, zh_places) = (placeholders(&english), placeholders(chinese));
    if en_places != zh_places {
        return Err((
            span,
            format!(
                "tr!: the Chinese of {english:?} in {CATALOGUE} has placeholders {zh_places:?}, the English {en_places:?}"
            ),
        ));
    }
    let mut zh_lit = Literal::string(chinese);
    zh_lit.set_span(span);
    let formatted = has_args || !en_places.is_empty() || english.contains("{{");
    let arm = |lit: Literal| -> TokenStream {
        let lit = TokenStream::from(TokenTree::Literal(lit));
        if formatted {
            let mut inner = lit;
            inner.extend(rest.clone());
            let mut ts: TokenStream = "::std::format!".parse().expect("a path");
            ts.extend([TokenTree::Group(Group::new(Delimiter::Parenthesis, inner))]);
            ts
        } else {
            lit
        }
    };
    let mut out: TokenStream = "match ::railcal::i18n::language()".parse().expect("tokens");
    let mut body: TokenStream = "::railcal::i18n::Language::ZhHans =>"
        .parse()
        .expect("tokens");
    body.extend(arm(zh_lit));
    body.extend(",".parse::<TokenStream>().expect("a comma"));
    body.extend("_ =>".parse::<TokenStream>().expect("tokens"));
    body.extend(arm(english_lit));
    body.extend(",".parse::<TokenStream>().expect("a comma"));
    out.extend([TokenTree::Group(Group::new(Delimiter::Brace, body))]);
    Ok(out)
}

/// The catalogue, read once per compilation.
fn catalogue() -> Result<&'static HashMap<String, String>, String> {
    static CELL: OnceLock<Result<HashMap<String, String>, String>> = OnceLock::new();
    CELL.get_or_init(|| {
        let dir =
            std::env::var_os("CARGO_MANIFEST_DIR").ok_or("tr!: CARGO_MANIFEST_DIR is not set")?;
        let path = PathBuf::from(dir).join(CATALOGUE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("tr!: cannot read {}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("tr!: {}: {e}", path.display()))
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// The placeholders of a format string: positional ones (`{}`, `{:.1}`) in order, then
/// the named and indexed ones sorted (a translation may reorder those).
fn placeholders(s: &str) -> Vec<String> {
    let mut positional = Vec::new();
    let mut named = Vec::new();
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '{' if chars.peek() == Some(&'{') => {
                chars.next();
            }
            '{' => {
                let inner: String = chars.by_ref().take_while(|&c| c != '}').collect();
                let name = inner.split(':').next().unwrap_or_default();
                if name.is_empty() {
                    positional.push(inner);
                } else {
                    named.push(inner);
                }
            }
            _ => {}
        }
    }
    named.sort();
    positional.extend(named);
    positional
}

/// The value of a string literal's source text: `"..."` with Rust's escapes, or `r#"..."#`.
fn unquote(src: &str) -> Option<String> {
    if let Some(raw) = src.strip_prefix('r') {
        let hashes = raw.len() - raw.trim_start_matches('#').len();
        let body = raw.get(hashes..raw.len().checked_sub(hashes)?)?;
        return Some(body.strip_prefix('"')?.strip_suffix('"')?.to_string());
    }
    let body = src.strip_prefix('"')?.strip_suffix('"')?;
    let mut out = String::with_capacity(body.len());
    let mut chars = body.chars();
    while let Some(c) = chars.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match chars.next()? {
            'n' => out.push('\n'),
            't' => out.push('\t'),
            'r' => out.push('\r'),
            '0' => out.push('\0'),
            '\\' => out.push('\\'),
            '"' => out.push('"'),
            '\'' => out.push('\''),
            'u' => {
                let hex: String = chars.by_ref().skip(1).take_while(|&c| c != '}').collect();
                out.push(char::from_u32(u32::from_str_radix(&hex, 16).ok()?)?);
            }
            '\n' => {
                // A line continuation: the newline and the next line's indentation go.
                let rest: String = chars.clone().collect();
                let trimmed = rest.trim_start();
                chars = body[body.len() - trimmed.len()..].chars();
            }
            _ => return None,
        }
    }
    Some(out)
}

fn compile_error(span: Span, message: &str) -> TokenStream {
    let mut lit = Literal::string(message);
    lit.set_span(span);
    let mut ts: TokenStream = "::core::compile_error!".parse().expect("a path");
    ts.extend([TokenTree::Group(Group::new(
        Delimiter::Parenthesis,
        TokenStream::from(TokenTree::Literal(lit)),
    ))]);
    ts
}

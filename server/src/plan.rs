//! Floor-plan images, checked before they are stored: a PNG is decoded
//! whole (row by row, so an 8192 × 8192 plan costs one row of memory, not
//! 256 MB) to refuse a corrupt file, and may be at most
//! [`MAX_PLAN_SIDE`] pixels a side; an SVG is parsed as XML (no DTD), its
//! root must be an SVG `<svg>` element with a size, and it may hold no
//! script: no `<script>` or `<foreignObject>`, no XHTML element, no `on…`
//! event attribute, no animation of `href` or of an event attribute, and no
//! reference outside the file (`href`, `xlink:href`, CSS `url(…)` or
//! `@import`, `<?xml-stylesheet?>`), except `#fragment` and `data:image/…`
//! ones. The route answers plans with a `Content-Security-Policy` that runs
//! nothing as well (routes/plans.rs): these checks are the first wall, not
//! the only one.

use std::io::Cursor;

use retroloc_proto::map::MAX_COORDINATE_M;
use retroloc_proto::wire::{PlanMediaType, PlanPlacement};

/// The widest or tallest a PNG plan may be, pixels.
pub const MAX_PLAN_SIDE: u32 = 8192;

/// The most XML nodes an SVG plan may have (a large architectural drawing
/// has tens of thousands).
pub const MAX_SVG_NODES: u32 = 1_000_000;

const SVG_NS: &str = "http://www.w3.org/2000/svg";
const XHTML_NS: &str = "http://www.w3.org/1999/xhtml";

/// A plan refused: what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The bytes are not a whole, valid PNG.
    #[error("plan: not a PNG: {0}")]
    NotPng(String),
    /// The PNG is larger than [`MAX_PLAN_SIDE`].
    #[error(
        "plan: the PNG is {width}x{height} pixels; a plan may be at most \
         {MAX_PLAN_SIDE}x{MAX_PLAN_SIDE}"
    )]
    TooManyPixels {
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
    },
    /// The bytes are not UTF-8 XML, or not an SVG document.
    #[error("plan: not an SVG: {0}")]
    NotSvg(String),
    /// The SVG holds an element that can run script or embed HTML.
    #[error("plan: svg has a <{0}> element")]
    Element(String),
    /// An element carries an event attribute (`onload`, `onclick`…).
    #[error("plan: svg element <{element}> has an event attribute {attribute}")]
    EventAttribute {
        /// The element's name.
        element: String,
        /// The attribute's name.
        attribute: String,
    },
    /// An animation sets `href` or an event attribute.
    #[error("plan: svg element <{element}> animates the attribute {attribute}")]
    Animation {
        /// The element's name.
        element: String,
        /// The animated attribute.
        attribute: String,
    },
    /// A reference outside the file.
    #[error(
        "plan: svg element <{element}> refers outside the file ({attribute}: {value:?}); \
         only #fragment and data:image/ references are allowed"
    )]
    External {
        /// The element's name (`?xml-stylesheet` for that instruction).
        element: String,
        /// Where the reference is (`href`, `style`, `<style> text`).
        attribute: String,
        /// The reference, cut to 80 characters.
        value: String,
    },
    /// No usable `width`, `height` or `viewBox`.
    #[error("plan: svg size: {0}")]
    SvgSize(String),
}

/// What the checks learned of a plan image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanImage {
    /// Its kind.
    pub media_type: PlanMediaType,
    /// Width, pixels (an SVG's in CSS pixels).
    pub width_px: f64,
    /// Height, pixels.
    pub height_px: f64,
}

/// Checks a plan image of the declared media type.
pub fn check_plan(media_type: PlanMediaType, bytes: &[u8]) -> Result<PlanImage, PlanError> {
    let (width_px, height_px) = match media_type {
        PlanMediaType::Png => check_png(bytes)?,
        PlanMediaType::Svg => check_svg(bytes)?,
    };
    Ok(PlanImage {
        media_type,
        width_px,
        height_px,
    })
}

/// Refuses a placement that cannot lie on a floor, naming the parameter:
/// a scale that is not a positive number, a corner or an angle that is
/// not finite, a plan that reaches farther than the map's coordinates
/// may (`MAX_COORDINATE_M`).
pub fn check_placement(p: &PlanPlacement, image: &PlanImage) -> Result<(), String> {
    if !(p.m_per_px.is_finite() && p.m_per_px > 0.0) {
        return Err(format!(
            "m_per_px: must be a positive number, not {}",
            p.m_per_px
        ));
    }
    for (name, v) in [
        ("x_m", p.x_m),
        ("y_m", p.y_m),
        ("rotation_deg", p.rotation_deg),
    ] {
        if !v.is_finite() {
            return Err(format!("{name}: must be a finite number, not {v}"));
        }
    }
    let reach = p.x_m.abs().max(p.y_m.abs()) + p.m_per_px * image.width_px.hypot(image.height_px);
    if reach > MAX_COORDINATE_M {
        return Err(format!(
            "the plan reaches {reach:.0} m from the building's origin; map coordinates stay \
             within {MAX_COORDINATE_M} m (check m_per_px, x_m, y_m)"
        ));
    }
    Ok(())
}

fn check_png(bytes: &[u8]) -> Result<(f64, f64), PlanError> {
    let not_png = |e: png::DecodingError| PlanError::NotPng(e.to_string());
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    let (width, height) = {
        let info = decoder.read_header_info().map_err(not_png)?;
        (info.width, info.height)
    };
    if width > MAX_PLAN_SIDE || height > MAX_PLAN_SIDE {
        return Err(PlanError::TooManyPixels { width, height });
    }
    let mut reader = decoder.read_info().map_err(not_png)?;
    let mut rows = 0u64;
    while reader.next_row().map_err(not_png)?.is_some() {
        rows += 1;
    }
    if rows == 0 {
        return Err(PlanError::NotPng("no image rows".into()));
    }
    // The chunks after the image, to the end (a cut file fails here).
    reader.finish().map_err(not_png)?;
    Ok((f64::from(width), f64::from(height)))
}

/// Cuts a reference for a message.
fn cut(value: &str) -> String {
    value.chars().take(80).collect()
}

/// Whether a reference stays inside the file.
fn is_local(reference: &str) -> bool {
    let r = reference.trim();
    r.starts_with('#')
        || r.get(..11)
            .is_some_and(|p| p.eq_ignore_ascii_case("data:image/"))
}

/// The first reference of a CSS text (`url(…)`, `@import`) that leaves
/// the file.
fn external_in_css(css: &str) -> Option<String> {
    let lower = css.to_ascii_lowercase();
    if let Some(at) = lower.find("@import") {
        return Some(cut(&css[at..]));
    }
    let mut from = 0;
    while let Some(at) = lower[from..].find("url(") {
        let start = from + at + 4;
        let end = lower[start..].find(')').map_or(css.len(), |e| start + e);
        let target = css[start..end]
            .trim()
            .trim_matches(|c| c == '"' || c == '\'');
        if !is_local(target) {
            return Some(cut(target));
        }
        from = end;
    }
    None
}

/// A length of the root's `width` or `height` in CSS pixels; `None` for
/// relative units (`%`, `em`), which leave the size to the `viewBox`.
fn svg_length(name: &str, text: &str) -> Result<Option<f64>, PlanError> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E')))
        .unwrap_or(t.len());
    // An exponent's `e` is not the start of `em` or `ex`.
    let split = if t[..split].ends_with(['e', 'E']) {
        split - 1
    } else {
        split
    };
    let (number, unit) = t.split_at(split);
    let per_unit = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "px" => 1.0,
        "in" => 96.0,
        "cm" => 96.0 / 2.54,
        "mm" => 96.0 / 25.4,
        "q" => 96.0 / 101.6,
        "pt" => 96.0 / 72.0,
        "pc" => 16.0,
        "%" | "em" | "ex" | "rem" | "vw" | "vh" => return Ok(None),
        other => {
            return Err(PlanError::SvgSize(format!(
                "{name}=\"{}\": unknown unit {other:?}",
                cut(text)
            )));
        }
    };
    let v: f64 = number
        .parse()
        .map_err(|_| PlanError::SvgSize(format!("{name}=\"{}\" is not a length", cut(text))))?;
    let px = v * per_unit;
    if !(px.is_finite() && px > 0.0) {
        return Err(PlanError::SvgSize(format!(
            "{name}=\"{}\" must be positive",
            cut(text)
        )));
    }
    Ok(Some(px))
}

/// The width and height of a `viewBox` (`min-x min-y width height`).
fn view_box(text: &str) -> Result<(f64, f64), PlanError> {
    let bad = || {
        PlanError::SvgSize(format!(
            "viewBox=\"{}\" is not four numbers with a positive width and height",
            cut(text)
        ))
    };
    let v: Vec<f64> = text
        .split(|c: char| c.is_ascii_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    match v[..] {
        [x, y, w, h] if [x, y, w, h].iter().all(|v| v.is_finite()) && w > 0.0 && h > 0.0 => {
            Ok((w, h))
        }
        _ => Err(bad()),
    }
}

/// The size an SVG is drawn at: `width` and `height`, one of them with
/// the `viewBox`'s aspect, or the `viewBox`'s.
fn svg_size(root: roxmltree::Node<'_, '_>) -> Result<(f64, f64), PlanError> {
    let w = root
        .attribute("width")
        .map(|t| svg_length("width", t))
        .transpose()?
        .flatten();
    let h = root
        .attribute("height")
        .map(|t| svg_length("height", t))
        .transpose()?
        .flatten();
    let vb = root.attribute("viewBox").map(view_box).transpose()?;
    match (w, h, vb) {
        (Some(w), Some(h), _) => Ok((w, h)),
        (Some(w), None, Some((vw, vh))) => Ok((w, w * vh / vw)),
        (None, Some(h), Some((vw, vh))) => Ok((h * vw / vh, h)),
        (None, None, Some(size)) => Ok(size),
        _ => Err(PlanError::SvgSize(
            "the root element needs a width and a height in absolute units, or a viewBox".into(),
        )),
    }
}

fn check_svg(bytes: &[u8]) -> Result<(f64, f64), PlanError> {
    let text =
        std::str::from_utf8(bytes).map_err(|e| PlanError::NotSvg(format!("not UTF-8: {e}")))?;
    let options = roxmltree::ParsingOptions {
        allow_dtd: false,
        nodes_limit: MAX_SVG_NODES,
    };
    let doc = roxmltree::Document::parse_with_options(text, options)
        .map_err(|e| PlanError::NotSvg(e.to_string()))?;
    let root = doc.root_element();
    if root.tag_name().name() != "svg" {
        return Err(PlanError::NotSvg(format!(
            "the root element is <{}>, not <svg>",
            root.tag_name().name()
        )));
    }
    if root.tag_name().namespace() != Some(SVG_NS) {
        return Err(PlanError::NotSvg(format!(
            "the root element lacks xmlns=\"{SVG_NS}\" (browsers would not draw it)"
        )));
    }
    for node in doc.descendants() {
        if let Some(pi) = node.pi() {
            if pi.target.eq_ignore_ascii_case("xml-stylesheet") {
                return Err(PlanError::External {
                    element: "?xml-stylesheet".into(),
                    attribute: "href".into(),
                    value: cut(pi.value.unwrap_or("")),
                });
            }
            continue;
        }
        if !node.is_element() {
            continue;
        }
        let name = node.tag_name().name();
        if name.eq_ignore_ascii_case("script")
            || name.eq_ignore_ascii_case("foreignObject")
            || node.tag_name().namespace() == Some(XHTML_NS)
        {
            return Err(PlanError::Element(name.to_string()));
        }
        if name.eq_ignore_ascii_case("style") {
            let css: String = node
                .children()
                .filter_map(|c| c.text())
                .collect::<Vec<_>>()
                .concat();
            if let Some(value) = external_in_css(&css) {
                return Err(PlanError::External {
                    element: name.into(),
                    attribute: "<style> text".into(),
                    value,
                });
            }
        }
        for a in node.attributes() {
            let attr = a.name();
            let lower = attr.to_ascii_lowercase();
            if lower.starts_with("on") {
                return Err(PlanError::EventAttribute {
                    element: name.into(),
                    attribute: attr.into(),
                });
            }
            if lower == "attributename" {
                let target = a
                    .value()
                    .rsplit(':')
                    .next()
                    .unwrap_or("")
                    .to_ascii_lowercase();
                if target == "href" || target.starts_with("on") {
                    return Err(PlanError::Animation {
                        element: name.into(),
                        attribute: a.value().into(),
                    });
                }
            }
            if lower == "href" && !is_local(a.value()) {
                return Err(PlanError::External {
                    element: name.into(),
                    attribute: attr.into(),
                    value: cut(a.value()),
                });
            }
            if let Some(value) = external_in_css(a.value()) {
                return Err(PlanError::External {
                    element: name.into(),
                    attribute: attr.into(),
                    value,
                });
            }
        }
    }
    svg_size(root)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn svg(inner: &str) -> String {
        format!(
            r#"<?xml version="1.0"?><svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" width="400" height="300">{inner}</svg>"#
        )
    }

    fn png(width: u32, height: u32) -> Vec<u8> {
        let img = image::GrayImage::from_pixel(width, height, image::Luma([200]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    #[track_caller]
    fn refused(text: &str, expected: &str) {
        let e = check_plan(PlanMediaType::Svg, text.as_bytes()).unwrap_err();
        assert!(
            e.to_string().contains(expected),
            "{e}\n  expected: {expected}"
        );
    }

    #[test]
    fn pngs_are_decoded_whole_and_bounded() {
        let ok = check_plan(PlanMediaType::Png, &png(40, 30)).unwrap();
        assert_eq!((ok.width_px, ok.height_px), (40.0, 30.0));
        let mut cut_short = png(40, 30);
        cut_short.truncate(cut_short.len() - 20);
        let e = check_plan(PlanMediaType::Png, &cut_short).unwrap_err();
        assert!(e.to_string().starts_with("plan: not a PNG: "), "{e}");
        let mut corrupt = png(40, 30);
        let mid = corrupt.len() / 2;
        corrupt[mid] ^= 0xff;
        let e = check_plan(PlanMediaType::Png, &corrupt).unwrap_err();
        assert!(e.to_string().starts_with("plan: not a PNG: "), "{e}");
        let e = check_plan(PlanMediaType::Png, b"GIF89a").unwrap_err();
        assert!(e.to_string().starts_with("plan: not a PNG: "), "{e}");
        // 8193 pixels wide: refused from the header, before any row.
        let e = check_plan(PlanMediaType::Png, &png(8193, 1)).unwrap_err();
        assert_eq!(
            e,
            PlanError::TooManyPixels {
                width: 8193,
                height: 1
            }
        );
    }

    #[test]
    fn clean_svgs_pass_with_their_size() {
        let ok = check_plan(
            PlanMediaType::Svg,
            svg(
                r##"<style>.w{fill:url(#g)}</style><defs><linearGradient id="g"/></defs>
                <use xlink:href="#g"/><image href="data:image/png;base64,iVBO"/>
                <rect class="w" width="10" height="10" style="fill:url('#g')"/>"##,
            )
            .as_bytes(),
        )
        .unwrap();
        assert_eq!((ok.width_px, ok.height_px), (400.0, 300.0));
        let size = |attrs: &str| {
            let text = format!(r#"<svg xmlns="http://www.w3.org/2000/svg" {attrs}/>"#);
            let p = check_plan(PlanMediaType::Svg, text.as_bytes()).unwrap();
            (p.width_px, p.height_px)
        };
        assert_eq!(size(r#"viewBox="0 0 1200 800""#), (1200.0, 800.0));
        assert_eq!(
            size(r#"width="600" viewBox="0,0,1200,800""#),
            (600.0, 400.0)
        );
        assert_eq!(
            size(r#"width="100%" height="100%" viewBox="0 0 50 20""#),
            (50.0, 20.0)
        );
        let (w, h) = size(r#"width="25.4mm" height="1in""#);
        assert!((w - 96.0).abs() < 1e-9 && (h - 96.0).abs() < 1e-9);
        assert_eq!(size(r#"width="1e2px" height="2E1""#), (100.0, 20.0));
    }

    #[test]
    fn scripts_events_and_external_references_are_refused_by_name() {
        refused(
            &svg("<script>alert(1)</script>"),
            "plan: svg has a <script> element",
        );
        refused(
            &svg("<foreignObject><div/></foreignObject>"),
            "plan: svg has a <foreignObject> element",
        );
        refused(
            &svg(r#"<p xmlns="http://www.w3.org/1999/xhtml"/>"#),
            "plan: svg has a <p> element",
        );
        refused(
            &svg(r#"<rect onclick="alert(1)"/>"#),
            "plan: svg element <rect> has an event attribute onclick",
        );
        refused(
            &svg(r#"<a><set attributeName="href" to="javascript:alert(1)"/></a>"#),
            "plan: svg element <set> animates the attribute href",
        );
        refused(
            &svg(r#"<image xlink:href="http://example.com/x.png"/>"#),
            r#"plan: svg element <image> refers outside the file (href: "http://example.com/x.png")"#,
        );
        refused(
            &svg(r#"<a href="javascript:alert(1)"/>"#),
            "refers outside the file (href: \"javascript:alert(1)\")",
        );
        refused(
            &svg(r#"<use href="other.svg#x"/>"#),
            "plan: svg element <use> refers outside the file",
        );
        refused(
            &svg(r#"<rect style="fill:url(https://example.com/p.svg#a)"/>"#),
            "(style: \"https://example.com/p.svg#a\")",
        );
        refused(
            &svg("<style>@import url(x.css);</style>"),
            "plan: svg element <style> refers outside the file (<style> text: \"@import",
        );
        refused(
            r#"<?xml version="1.0"?><?xml-stylesheet href="http://example.com/s.css"?><svg xmlns="http://www.w3.org/2000/svg" width="1" height="1"/>"#,
            "plan: svg element <?xml-stylesheet> refers outside the file",
        );
    }

    #[test]
    fn what_is_not_an_svg_is_named() {
        refused("<svg", "plan: not an SVG: ");
        refused(
            r#"<html xmlns="http://www.w3.org/2000/svg"/>"#,
            "plan: not an SVG: the root element is <html>, not <svg>",
        );
        refused(
            r#"<svg width="1" height="1"/>"#,
            "plan: not an SVG: the root element lacks xmlns",
        );
        refused(
            r#"<!DOCTYPE svg [<!ENTITY a "aaaa">]><svg xmlns="http://www.w3.org/2000/svg"/>"#,
            "plan: not an SVG: ",
        );
        refused(
            r#"<svg xmlns="http://www.w3.org/2000/svg"/>"#,
            "plan: svg size: the root element needs a width and a height",
        );
        refused(
            r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 0 10"/>"#,
            "plan: svg size: viewBox=\"0 0 0 10\" is not four numbers",
        );
        refused(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="-5" height="3"/>"#,
            "plan: svg size: width=\"-5\" must be positive",
        );
        let e = check_plan(PlanMediaType::Svg, &[0xff, 0xfe]).unwrap_err();
        assert!(
            e.to_string().starts_with("plan: not an SVG: not UTF-8"),
            "{e}"
        );
    }

    #[test]
    fn placements_off_the_building_are_refused() {
        let image = PlanImage {
            media_type: PlanMediaType::Png,
            width_px: 1000.0,
            height_px: 1000.0,
        };
        let p = PlanPlacement {
            m_per_px: 0.02,
            x_m: -5.0,
            y_m: 20.0,
            rotation_deg: 90.0,
        };
        assert!(check_placement(&p, &image).is_ok());
        for (bad, needle) in [
            (
                PlanPlacement { m_per_px: 0.0, ..p },
                "m_per_px: must be a positive",
            ),
            (
                PlanPlacement {
                    m_per_px: f64::NAN,
                    ..p
                },
                "m_per_px",
            ),
            (
                PlanPlacement {
                    x_m: f64::INFINITY,
                    ..p
                },
                "x_m: must be a finite",
            ),
            (
                PlanPlacement {
                    rotation_deg: f64::NAN,
                    ..p
                },
                "rotation_deg",
            ),
            (
                PlanPlacement {
                    m_per_px: 1000.0,
                    ..p
                },
                "reaches",
            ),
        ] {
            let e = check_placement(&bad, &image).unwrap_err();
            assert!(e.contains(needle), "{e}");
        }
    }
}

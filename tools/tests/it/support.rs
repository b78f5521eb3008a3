//! Running the binary and reading its SVG back: transforms, paths, texts.

use std::path::Path;
use std::process::{Command, Output};

/// Tolerance for lengths read back from the SVG, millimetres.
pub const TOL_MM: f64 = 1e-3;

/// Runs `retroloc` with `args` in `dir`.
pub fn retroloc(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_retroloc"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run retroloc")
}

/// Runs `retroloc` and asserts success; returns stdout.
#[track_caller]
pub fn retroloc_ok(dir: &Path, args: &[&str]) -> String {
    let out = retroloc(dir, args);
    assert!(
        out.status.success(),
        "retroloc {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// Runs `retroloc`, asserts failure with exactly one line on stderr that
/// contains every one of `needles`; returns that line.
#[track_caller]
pub fn retroloc_fails(dir: &Path, args: &[&str], needles: &[&str]) -> String {
    let out = retroloc(dir, args);
    assert!(!out.status.success(), "retroloc {args:?} should fail");
    let stderr = String::from_utf8(out.stderr).expect("utf-8 stderr");
    let line = stderr.trim_end().to_string();
    for n in needles {
        assert!(line.contains(n), "stderr of {args:?} lacks {n:?}:\n{line}");
    }
    line
}

/// A number attribute.
#[track_caller]
pub fn num(node: roxmltree::Node, name: &str) -> f64 {
    let v = node
        .attribute(name)
        .unwrap_or_else(|| panic!("<{}> has no {name}", node.tag_name().name()));
    v.parse()
        .unwrap_or_else(|_| panic!("{name}={v:?} is not a number"))
}

/// The numbers of a whitespace/comma separated list (viewBox, path data
/// without letters).
pub fn numbers(s: &str) -> Vec<f64> {
    s.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse().unwrap_or_else(|_| panic!("{t:?} in {s:?}")))
        .collect()
}

/// Width and height of a `NNmm` document, checked against its viewBox
/// (which must start at 0 0): one user unit is one millimetre.
#[track_caller]
pub fn page_size_mm(root: roxmltree::Node) -> (f64, f64) {
    let mm = |name: &str| -> f64 {
        let v = root.attribute(name).expect("width/height");
        let n = v
            .strip_suffix("mm")
            .unwrap_or_else(|| panic!("{name}={v:?} is not in mm"));
        n.parse().expect("number")
    };
    let (w, h) = (mm("width"), mm("height"));
    let vb = numbers(root.attribute("viewBox").expect("viewBox"));
    assert_eq!(vb.len(), 4);
    assert!(vb[0] == 0.0 && vb[1] == 0.0, "viewBox origin {vb:?}");
    assert!(
        (vb[2] - w).abs() < TOL_MM && (vb[3] - h).abs() < TOL_MM,
        "viewBox {vb:?} vs {w}x{h} mm"
    );
    (w, h)
}

/// The offset of a `translate(x y)` transform.
#[track_caller]
pub fn translate(node: roxmltree::Node) -> (f64, f64) {
    let t = node.attribute("transform").expect("transform");
    let inner = t
        .strip_prefix("translate(")
        .and_then(|s| s.strip_suffix(')'))
        .unwrap_or_else(|| panic!("not a translate: {t:?}"));
    let v = numbers(inner);
    assert_eq!(v.len(), 2, "{t:?}");
    (v[0], v[1])
}

/// The subpaths of a path made of absolute `M`, `L` and `z` commands, as
/// point lists.
#[track_caller]
pub fn subpaths(d: &str) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    for token in d.split_whitespace() {
        let (cmd, rest) = token.split_at(1);
        match cmd {
            "M" => out.push(Vec::new()),
            "L" => {}
            "z" | "Z" => continue,
            other => panic!("unexpected path command {other:?} in {d:?}"),
        }
        let v = numbers(rest);
        assert_eq!(v.len(), 2, "{token:?}");
        out.last_mut().expect("starts with M").push((v[0], v[1]));
    }
    out
}

/// An axis-aligned box, millimetres: left, top, right, bottom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bbox {
    pub left: f64,
    pub top: f64,
    pub right: f64,
    pub bottom: f64,
}

impl Bbox {
    pub fn of_points(points: impl IntoIterator<Item = (f64, f64)>) -> Bbox {
        let mut b = Bbox {
            left: f64::INFINITY,
            top: f64::INFINITY,
            right: f64::NEG_INFINITY,
            bottom: f64::NEG_INFINITY,
        };
        for (x, y) in points {
            b = b.union(Bbox {
                left: x,
                top: y,
                right: x,
                bottom: y,
            });
        }
        b
    }

    pub fn union(self, o: Bbox) -> Bbox {
        Bbox {
            left: self.left.min(o.left),
            top: self.top.min(o.top),
            right: self.right.max(o.right),
            bottom: self.bottom.max(o.bottom),
        }
    }

    pub fn shifted(self, (dx, dy): (f64, f64)) -> Bbox {
        Bbox {
            left: self.left + dx,
            top: self.top + dy,
            right: self.right + dx,
            bottom: self.bottom + dy,
        }
    }

    pub fn overlaps(&self, o: &Bbox) -> bool {
        self.left < o.right && o.left < self.right && self.top < o.bottom && o.top < self.bottom
    }

    pub fn inside(&self, o: &Bbox) -> bool {
        self.left >= o.left - TOL_MM
            && self.top >= o.top - TOL_MM
            && self.right <= o.right + TOL_MM
            && self.bottom <= o.bottom + TOL_MM
    }
}

/// The box a label line may cover: a monospace font advances 0.6 em per
/// character (an upper estimate: DejaVu Sans Mono's is 0.602), and glyphs
/// reach one em above the baseline and 0.25 em below (DejaVu: 0.93, 0.24).
pub fn text_bbox(text: roxmltree::Node, inherited_anchor: Option<&str>) -> Bbox {
    let x = num(text, "x");
    let y = num(text, "y");
    let font = num(text, "font-size");
    let chars = text.text().unwrap_or("").trim().chars().count() as f64;
    let w = chars * 0.61 * font;
    let anchor = text
        .attribute("text-anchor")
        .or(inherited_anchor)
        .unwrap_or("start");
    let left = match anchor {
        "middle" => x - w / 2.0,
        "end" => x - w,
        _ => x,
    };
    Bbox {
        left,
        top: y - font,
        right: left + w,
        bottom: y + 0.25 * font,
    }
}

/// Elements below `node` with this `class`.
pub fn by_class<'a, 'i>(
    node: roxmltree::Node<'a, 'i>,
    class: &'a str,
) -> impl Iterator<Item = roxmltree::Node<'a, 'i>> + 'a {
    node.descendants()
        .filter(move |n| n.is_element() && n.attribute("class") == Some(class))
}

//! OpenCV's camera calibration files — `camera_matrix`,
//! `distortion_coefficients`, `image_width`, `image_height` — in the YAML
//! (`%YAML:1.0`, `!!opencv-matrix`) and JSON forms that OpenCV's
//! `FileStorage` writes, read into a [`CameraModel`].
//!
//! YAML is read by `yaml-rust2` (tags such as `!!opencv-matrix` are
//! ignored); ROS-style files (the same keys, no tags, a flat `data` list)
//! read as well. The text is outside input (a wearable's hello, an HTTP
//! form), so every reader here works in time and memory linear in the
//! text, under fixed limits: [`MAX_TEXT_BYTES`], [`MAX_DEPTH`],
//! [`MAX_NODES`].

use retroloc_core::camera::{CameraModel, Distortion};

/// The longest calibration text read (OpenCV's files with per-view
/// errors and extrinsics of a hundred views are some 20 KB).
pub const MAX_TEXT_BYTES: usize = 256 << 10;
/// The deepest nesting of collections read (OpenCV writes three).
pub const MAX_DEPTH: usize = 16;
/// The most values (scalars and collections) a document may hold.
pub const MAX_NODES: usize = 50_000;

/// Why a calibration file cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpenCvError {
    /// The text is not YAML or JSON of the expected shape.
    #[error("line {line}: {message}")]
    Syntax {
        /// Line of the fault, from 1.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A required field is absent.
    #[error("{field}: missing")]
    Missing {
        /// The field's name.
        field: &'static str,
    },
    /// A field is present but wrong.
    #[error("{field}: {message}")]
    Invalid {
        /// The field's path (`camera_matrix.data[4]`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The numbers describe no camera.
    #[error(transparent)]
    Camera(#[from] retroloc_core::Error),
    /// The text is longer than [`MAX_TEXT_BYTES`].
    #[error("the calibration file is {bytes} bytes; at most {MAX_TEXT_BYTES} are read")]
    TooLong {
        /// Its length.
        bytes: usize,
    },
}

fn check_length(text: &str) -> Result<(), OpenCvError> {
    if text.len() > MAX_TEXT_BYTES {
        return Err(OpenCvError::TooLong { bytes: text.len() });
    }
    Ok(())
}

/// Reads a calibration file in either form: JSON if its first non-blank
/// character is `{`, else YAML.
pub fn parse_opencv_calibration(text: &str) -> Result<CameraModel, OpenCvError> {
    if text.trim_start().starts_with('{') {
        parse_opencv_json(text)
    } else {
        parse_opencv_yaml(text)
    }
}

/// Reads the YAML form (`%YAML:1.0` with `!!opencv-matrix` nodes).
pub fn parse_opencv_yaml(text: &str) -> Result<CameraModel, OpenCvError> {
    check_length(text)?;
    let root = yaml::parse(text)?;
    camera_from(&root)
}

/// Reads the JSON form (`{"camera_matrix": {"type_id": "opencv-matrix",
/// "rows": 3, "cols": 3, "dt": "d", "data": [...]}, ...}`). Numbers written
/// as OpenCV's YAML writes them (`0.`, `1.`) are tolerated.
pub fn parse_opencv_json(text: &str) -> Result<CameraModel, OpenCvError> {
    check_length(text)?;
    // serde_json refuses nesting deeper than 128 levels, so the recursive
    // conversion below is bounded too.
    let value: serde_json::Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(first) => serde_json::from_str(&complete_trailing_dots(text)).map_err(|_| {
            OpenCvError::Syntax {
                line: first.line(),
                message: first.to_string(),
            }
        })?,
    };
    camera_from(&Node::from_json(&value))
}

/// A parsed document node.
#[derive(Debug, Clone, PartialEq)]
enum Node {
    /// A scalar, as written (quotes removed).
    Scalar(String),
    /// A sequence.
    Seq(Vec<Node>),
    /// A mapping, in order.
    Map(Vec<(String, Node)>),
}

impl Node {
    fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    fn from_json(v: &serde_json::Value) -> Node {
        use serde_json::Value;
        match v {
            Value::Null => Node::Scalar(String::new()),
            Value::Bool(b) => Node::Scalar(b.to_string()),
            Value::Number(n) => Node::Scalar(n.to_string()),
            Value::String(s) => Node::Scalar(s.clone()),
            Value::Array(a) => Node::Seq(a.iter().map(Node::from_json).collect()),
            Value::Object(o) => Node::Map(
                o.iter()
                    .map(|(k, v)| (k.clone(), Node::from_json(v)))
                    .collect(),
            ),
        }
    }
}

/// The camera model from a parsed document.
fn camera_from(root: &Node) -> Result<CameraModel, OpenCvError> {
    if !matches!(root, Node::Map(_)) {
        return Err(OpenCvError::Syntax {
            line: 1,
            message: "the document is not a mapping of named fields".into(),
        });
    }
    let width = size(root, "image_width")?;
    let height = size(root, "image_height")?;
    let k = matrix(root, "camera_matrix")?;
    let field = |m: &str| OpenCvError::Invalid {
        field: "camera_matrix".into(),
        message: m.into(),
    };
    let (k, rows, cols) = k;
    if (rows, cols) != (3, 3) || k.len() != 9 {
        return Err(field(&format!(
            "expected a 3x3 matrix, got {rows}x{cols} with {} numbers",
            k.len()
        )));
    }
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    if k[1].abs() > 1e-9 * fx.abs().max(1.0) {
        return Err(field(&format!("skew {} is not modelled (must be 0)", k[1])));
    }
    let bottom = [k[3], k[6], k[7], k[8]];
    if bottom
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > 1e-9)
    {
        return Err(field("expected rows [fx 0 cx; 0 fy cy; 0 0 1]"));
    }
    let (d, rows, cols) = matrix(root, "distortion_coefficients")?;
    if rows != 1 && cols != 1 {
        return Err(OpenCvError::Invalid {
            field: "distortion_coefficients".into(),
            message: format!("expected a row or column vector, got {rows}x{cols}"),
        });
    }
    let dist = Distortion::from_opencv(&d).map_err(|e| OpenCvError::Invalid {
        field: "distortion_coefficients".into(),
        message: e.to_string(),
    })?;
    Ok(CameraModel::new(width, height, [fx, fy, cx, cy], dist)?)
}

/// A positive image size field.
fn size(root: &Node, field: &'static str) -> Result<u32, OpenCvError> {
    let node = root.get(field).ok_or(OpenCvError::Missing { field })?;
    let bad = |m: String| OpenCvError::Invalid {
        field: field.into(),
        message: m,
    };
    let Node::Scalar(s) = node else {
        return Err(bad("expected a number".into()));
    };
    match s.trim().parse::<u32>() {
        Ok(v) if v > 0 => Ok(v),
        _ => Err(bad(format!("expected a positive integer, got {s:?}"))),
    }
}

/// A matrix field: an `opencv-matrix` mapping (`rows`, `cols`, `data`), a
/// flat list, or a list of rows. Returns the numbers row-major, rows, cols.
fn matrix(root: &Node, field: &'static str) -> Result<(Vec<f64>, usize, usize), OpenCvError> {
    let node = root.get(field).ok_or(OpenCvError::Missing { field })?;
    let bad = |path: String, m: String| OpenCvError::Invalid {
        field: path,
        message: m,
    };
    match node {
        Node::Map(_) => {
            let dim = |key: &str| -> Result<usize, OpenCvError> {
                let path = format!("{field}.{key}");
                match node.get(key) {
                    Some(Node::Scalar(s)) => s
                        .trim()
                        .parse::<usize>()
                        .map_err(|_| bad(path, format!("expected an integer, got {s:?}"))),
                    Some(_) => Err(bad(path, "expected an integer".into())),
                    None => Err(bad(path, "missing".into())),
                }
            };
            let (rows, cols) = (dim("rows")?, dim("cols")?);
            let dt = match node.get("dt") {
                Some(Node::Scalar(dt)) => Some(dt.trim()),
                _ => None,
            };
            if let Some(dt) = dt.filter(|d| !matches!(*d, "d" | "f")) {
                return Err(bad(
                    format!("{field}.dt"),
                    format!("expected \"d\" or \"f\", got {dt:?}"),
                ));
            }
            let path = format!("{field}.data");
            let data = match node.get("data") {
                Some(Node::Seq(items)) => numbers(items, &path)?,
                Some(_) => return Err(bad(path, "expected a list of numbers".into())),
                None => return Err(bad(path, "missing".into())),
            };
            let needed = rows.checked_mul(cols).filter(|&n| n <= MAX_NODES);
            if needed != Some(data.len()) {
                return Err(bad(
                    path,
                    match needed {
                        Some(n) => format!("{rows}x{cols} needs {n} numbers, got {}", data.len()),
                        None => format!("{rows}x{cols} is larger than any calibration matrix"),
                    },
                ));
            }
            Ok((data, rows, cols))
        }
        Node::Seq(items)
            if items.iter().all(|i| matches!(i, Node::Seq(_))) && !items.is_empty() =>
        {
            let mut data = Vec::new();
            let mut cols = None;
            for (r, row) in items.iter().enumerate() {
                let Node::Seq(row) = row else { continue };
                let path = format!("{field}[{r}]");
                let v = numbers(row, &path)?;
                if *cols.get_or_insert(v.len()) != v.len() {
                    return Err(bad(path, "rows of different lengths".into()));
                }
                data.extend(v);
            }
            let cols = cols.unwrap_or(0);
            Ok((data, items.len(), cols))
        }
        Node::Seq(items) => {
            let data = numbers(items, field)?;
            let n = data.len();
            // A flat list: a 3x3 matrix has nine numbers; a vector is a row.
            if field == "camera_matrix" && n == 9 {
                Ok((data, 3, 3))
            } else {
                Ok((data, 1, n))
            }
        }
        Node::Scalar(_) => Err(bad(field.into(), "expected a matrix".into())),
    }
}

/// Finite numbers of a list of scalars.
fn numbers(items: &[Node], path: &str) -> Result<Vec<f64>, OpenCvError> {
    items
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let bad = |m: String| OpenCvError::Invalid {
                field: format!("{path}[{i}]"),
                message: m,
            };
            let Node::Scalar(s) = n else {
                return Err(bad("expected a number".into()));
            };
            match s.trim().parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(bad(format!("expected a finite number, got {s:?}"))),
            }
        })
        .collect()
}

/// `0.` -> `0.0` outside strings, so OpenCV-style reals parse as JSON.
fn complete_trailing_dots(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 16);
    let mut in_string = false;
    let mut escaped = false;
    let mut prev = ' ';
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        out.push(c);
        if in_string {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
        } else if c == '"' {
            in_string = true;
        } else if c == '.' && prev.is_ascii_digit() {
            let next_is_digit = chars.peek().is_some_and(|n| n.is_ascii_digit());
            if !next_is_digit {
                out.push('0');
            }
        }
        prev = c;
    }
    out
}

/// The YAML of calibration files, read with `yaml-rust2`'s event parser
/// into a [`Node`] tree built without recursion, under the limits of
/// [`MAX_TEXT_BYTES`], [`MAX_DEPTH`] and [`MAX_NODES`]. Aliases are refused
/// (OpenCV never writes them, and expanding them is how a short text
/// becomes a huge tree). OpenCV's non-standard `%YAML:1.0` directive line
/// is read as the comment it means.
mod yaml {
    use yaml_rust2::parser::{Event, Parser};
    use yaml_rust2::scanner::Marker;

    use super::{MAX_DEPTH, MAX_NODES, Node, OpenCvError};

    fn syntax(line: usize, message: impl Into<String>) -> OpenCvError {
        OpenCvError::Syntax {
            line,
            message: message.into(),
        }
    }

    /// A collection being built.
    enum Open {
        Seq(Vec<Node>),
        /// Entries so far, and the key waiting for its value.
        Map(Vec<(String, Node)>, Option<String>),
    }

    /// Parses a document into its root node.
    pub(super) fn parse(text: &str) -> Result<Node, OpenCvError> {
        // `%YAML:1.0` is not a YAML 1.2 directive; blank it, keeping the
        // line numbers of everything after it.
        let text = match text.strip_prefix("%YAML:") {
            Some(rest) => {
                std::borrow::Cow::Owned(rest[rest.find('\n').unwrap_or(rest.len())..].to_string())
            }
            None => std::borrow::Cow::Borrowed(text),
        };
        let mut parser = Parser::new_from_str(&text);
        let mut stack: Vec<Open> = Vec::new();
        let mut nodes = 0usize;
        loop {
            let (event, mark) = parser
                .next_token()
                .map_err(|e| syntax(e.marker().line(), e.info().to_string()))?;
            let line = |m: &Marker| m.line();
            let done = match event {
                Event::StreamEnd => return Err(syntax(line(&mark), "empty document")),
                Event::Nothing | Event::StreamStart | Event::DocumentStart | Event::DocumentEnd => {
                    None
                }
                Event::Alias(_) => {
                    return Err(syntax(
                        line(&mark),
                        "aliases (`*name`) are not allowed in a calibration file",
                    ));
                }
                Event::SequenceStart(..) | Event::MappingStart(..) => {
                    if stack.len() >= MAX_DEPTH {
                        return Err(syntax(
                            line(&mark),
                            format!("nested deeper than {MAX_DEPTH} levels"),
                        ));
                    }
                    stack.push(if matches!(event, Event::SequenceStart(..)) {
                        Open::Seq(Vec::new())
                    } else {
                        Open::Map(Vec::new(), None)
                    });
                    None
                }
                Event::SequenceEnd | Event::MappingEnd => match stack.pop() {
                    Some(Open::Seq(items)) => Some(Node::Seq(items)),
                    Some(Open::Map(entries, _)) => Some(Node::Map(entries)),
                    None => return Err(syntax(line(&mark), "unbalanced collection")),
                },
                Event::Scalar(value, ..) => Some(Node::Scalar(value)),
            };
            let Some(node) = done else { continue };
            nodes += 1;
            if nodes > MAX_NODES {
                return Err(syntax(line(&mark), format!("more than {MAX_NODES} values")));
            }
            match stack.last_mut() {
                // The root is complete: later documents are ignored.
                None => return Ok(node),
                Some(Open::Seq(items)) => items.push(node),
                Some(Open::Map(entries, key)) => match key.take() {
                    Some(k) => entries.push((k, node)),
                    None => match node {
                        Node::Scalar(k) => *key = Some(k),
                        _ => {
                            return Err(syntax(line(&mark), "a mapping key must be a plain value"));
                        }
                    },
                },
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// As OpenCV's calibration sample writes it (`calibration.cpp`).
    const YAML: &str = r#"%YAML:1.0
---
calibration_time: "Tue 05 Mar 2024 10:12:31 AM CET"
nframes: 25
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
# flags:  +fix_principal_point +zero_tangent_dist
flags: 12
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 382., 0., 3.1950000000000000e+02, 0., 382.,
       2.3950000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.8000000000000003e-01, 9.0000000000000002e-02, 0., 0.,
       -1.2000000000000000e-02 ]
avg_reprojection_error: 3.1284123451234510e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 3.01234543e-01, 3.20987654e-01 ]
extrinsic_parameters: !!opencv-matrix
   rows: 2
   cols: 6
   dt: d
   data: [ -1.0e-01, 2.0e-02, 3.0e+00, 1.0e-01, 2.0e-01, 5.0e-01,
       -1.1e-01, 2.1e-02, 3.1e+00, 1.1e-01, 2.1e-01, 5.1e-01 ]
"#;

    /// As `FileStorage` writes JSON.
    const JSON: &str = r#"{
    "calibration_time": "Tue 05 Mar 2024 10:12:31 AM CET",
    "image_width": 640,
    "image_height": 480,
    "flags": 0,
    "camera_matrix": {
        "type_id": "opencv-matrix",
        "rows": 3,
        "cols": 3,
        "dt": "d",
        "data": [ 3.8200000000000000e+02, 0.0, 3.1950000000000000e+02, 0.0,
            3.8200000000000000e+02, 2.3950000000000000e+02, 0.0, 0.0, 1.0 ]
    },
    "distortion_coefficients": {
        "type_id": "opencv-matrix",
        "rows": 1,
        "cols": 5,
        "dt": "d",
        "data": [ -2.8000000000000003e-01, 9.0000000000000002e-02, 0.0, 0.0,
            -1.2000000000000000e-02 ]
    },
    "avg_reprojection_error": 3.1284123451234510e-01
}"#;

    #[track_caller]
    fn check_reference(text: &str) {
        let c = parse_opencv_calibration(text).unwrap();
        let r = CameraModel::reference();
        assert_eq!((c.width, c.height), (640, 480));
        assert_eq!([c.fx, c.fy, c.cx, c.cy], [r.fx, r.fy, r.cx, r.cy]);
        for (a, b) in c.dist.to_opencv().iter().zip(r.dist.to_opencv()) {
            assert!((a - b).abs() < 1e-15, "{a} vs {b}");
        }
    }

    #[test]
    fn opencv_yaml_and_json_read_alike() {
        check_reference(YAML);
        check_reference(JSON);
        // JSON with YAML-style reals (`0.`), and old files without `---`.
        check_reference(&JSON.replace("0.0,", "0.,"));
        check_reference(&YAML.replace("---\n", ""));
    }

    #[test]
    fn ros_style_yaml_and_nested_lists() {
        check_reference(
            "image_width: 640\nimage_height: 480\ncamera_name: narrow\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [382, 0, 319.5, 0, 382, 239.5, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.28, 0.09, 0, 0, -0.012]\n",
        );
        check_reference(
            r#"{"image_width": 640, "image_height": 480,
               "camera_matrix": [[382, 0, 319.5], [0, 382, 239.5], [0, 0, 1]],
               "distortion_coefficients": [[-0.28, 0.09, 0, 0, -0.012]]}"#,
        );
    }

    #[test]
    fn rational_and_long_models() {
        let text = YAML.replace("rows: 5\n", "rows: 8\n").replace(
            "-1.2000000000000000e-02 ]",
            "-1.2000000000000000e-02, 1e-3, 0., 0. ]",
        );
        let c = parse_opencv_calibration(&text).unwrap();
        assert_eq!(c.dist.k4, 1e-3);
        // 14 terms with the unmodelled ones zero are fine; non-zero are not.
        let zeros = YAML.replace("rows: 5\n", "rows: 14\n").replace(
            "-1.2000000000000000e-02 ]",
            "-1.2000000000000000e-02, 0., 0., 0., 0., 0., 0., 0., 0., 0. ]",
        );
        assert!(parse_opencv_calibration(&zeros).is_ok());
        let tilt = zeros.replace("0., 0., 0. ]", "0., 0., 0.1 ]");
        let e = parse_opencv_calibration(&tilt).unwrap_err();
        assert!(e.to_string().starts_with("distortion_coefficients:"), "{e}");
    }

    /// Every input the fuzz targets found or were given as a crash
    /// (`fuzz/crashes/`) is refused with an error, not a panic.
    #[test]
    fn the_fuzzers_crash_inputs_are_refused() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/crashes");
        let mut seen = 0;
        for target in std::fs::read_dir(&dir).unwrap() {
            for file in std::fs::read_dir(target.unwrap().path()).unwrap() {
                let bytes = std::fs::read(file.unwrap().path()).unwrap();
                let text = String::from_utf8_lossy(&bytes);
                assert!(crate::camera::parse_any_camera(&text).is_err());
                assert!(crate::parse_map(&text).is_err());
                seen += 1;
            }
        }
        assert!(seen >= 2, "{seen} crash inputs in {}", dir.display());
    }

    #[test]
    fn hostile_yaml_is_refused_by_its_limits() {
        // Nesting deeper than a stack could hold, as the first value.
        let deep = format!("%YAML:1.0\ncamera_matrix: {}", "[".repeat(10_000));
        check_error(&deep, "line 2: ");
        let deep_blocks: String = (0..40)
            .map(|i| format!("{}k{i}:\n", " ".repeat(i)))
            .collect();
        let e = parse_opencv_calibration(&format!("{deep_blocks}{}v: 1\n", " ".repeat(40)))
            .unwrap_err();
        assert!(e.to_string().contains("nested deeper than 16"), "{e}");
        // Aliases would multiply a short text into a huge tree.
        let laughs = "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\nb: &b [*a, *a, *a, *a]\n";
        let e = parse_opencv_calibration(laughs).unwrap_err();
        assert!(e.to_string().contains("aliases"), "{e}");
        // Long texts are refused unread; long lists stop at the value count.
        let long = format!("{YAML}{}", "# padding\n".repeat(MAX_TEXT_BYTES / 10));
        assert!(matches!(
            parse_opencv_calibration(&long),
            Err(OpenCvError::TooLong { .. })
        ));
        assert!(matches!(
            parse_opencv_json(&format!("{{{}", " ".repeat(MAX_TEXT_BYTES))),
            Err(OpenCvError::TooLong { .. })
        ));
        let many = format!("{YAML}extra: [{}0]\n", "0, ".repeat(MAX_NODES));
        let e = parse_opencv_calibration(&many).unwrap_err();
        assert!(e.to_string().contains("more than 50000 values"), "{e}");
        // A file of many lines under the limits reads (in linear time:
        // the old hand-written reader took a second on 20,000 lines).
        let lines = format!("{YAML}per_view: [\n{}  0 ]\n", "  0.5,\n".repeat(30_000));
        check_reference(&lines);
    }

    #[track_caller]
    fn check_error(text: &str, starts: &str) {
        let e = parse_opencv_calibration(text).unwrap_err();
        assert!(e.to_string().starts_with(starts), "{e}");
    }

    #[test]
    fn errors_name_the_field() {
        check_error(
            &YAML.replace("image_width: 640\n", ""),
            "image_width: missing",
        );
        check_error(
            &YAML.replace("image_height: 480", "image_height: big"),
            "image_height:",
        );
        check_error(
            &YAML.replace(" 0., 0., 1. ]", " 0., 1. ]"),
            "camera_matrix.data: 3x3 needs 9 numbers, got 8",
        );
        check_error(
            &YAML.replace("382., 0., 3.19", "382., abc, 3.19"),
            "camera_matrix.data[1]:",
        );
        check_error(
            &YAML.replace("382., 0., 3.19", "382., 1., 3.19"),
            "camera_matrix: skew",
        );
        check_error(
            &YAML.replace("rows: 5\n", "rows: 2\n"),
            "distortion_coefficients.data:",
        );
        check_error(
            &YAML.replace("distortion_coefficients", "distortion"),
            "distortion_coefficients: missing",
        );
        check_error(
            &YAML.replace("-1.2000000000000000e-02 ]", ".Nan ]"),
            "distortion_coefficients.data[4]:",
        );
        check_error(&YAML.replace("   cols: 3\n", "  cols: 3\n"), "line 14: ");
        check_error(&YAML.replace("0., 1. ]", "0., 1. "), "line 1");
        check_error(
            &JSON.replace("\"image_width\": 640,", "\"image_width\": 640"),
            "line",
        );
        check_error(
            &JSON.replace("[ 3.82", "[ -3.82"),
            "invalid camera: fx must be positive",
        );
    }
}

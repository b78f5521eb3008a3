//! OpenCV's camera calibration files — `camera_matrix`,
//! `distortion_coefficients`, `image_width`, `image_height` — in the YAML
//! (`%YAML:1.0`, `!!opencv-matrix`) and JSON forms that OpenCV's
//! `FileStorage` writes, read into a [`CameraModel`].
//!
//! The YAML reader is small and hand-written for the subset OpenCV emits:
//! block mappings by indentation, flow sequences and mappings (`[ ... ]`,
//! `{ ... }`, possibly over several lines), scalars plain or quoted, `#`
//! comments, tags (`!!opencv-matrix`) which it ignores. ROS-style files
//! (the same keys, no tags, a flat `data` list) read as well.

use retroloc_core::camera::{CameraModel, Distortion};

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
    let root = yaml::parse(text)?;
    camera_from(&root)
}

/// Reads the JSON form (`{"camera_matrix": {"type_id": "opencv-matrix",
/// "rows": 3, "cols": 3, "dt": "d", "data": [...]}, ...}`). Numbers written
/// as OpenCV's YAML writes them (`0.`, `1.`) are tolerated.
pub fn parse_opencv_json(text: &str) -> Result<CameraModel, OpenCvError> {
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
            if data.len() != rows * cols {
                return Err(bad(
                    path,
                    format!(
                        "{rows}x{cols} needs {} numbers, got {}",
                        rows * cols,
                        data.len()
                    ),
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

/// The YAML subset that OpenCV's `FileStorage` writes.
mod yaml {
    use super::{Node, OpenCvError};

    /// One meaningful line: number, indentation, text without comment.
    struct Line {
        no: usize,
        indent: usize,
        text: String,
    }

    fn syntax(line: usize, message: impl Into<String>) -> OpenCvError {
        OpenCvError::Syntax {
            line,
            message: message.into(),
        }
    }

    /// Parses a document into its root mapping.
    pub(super) fn parse(text: &str) -> Result<Node, OpenCvError> {
        let mut lines = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let no = i + 1;
            if raw.starts_with('%') || raw.trim() == "---" || raw.trim() == "..." {
                continue;
            }
            let lead = &raw[..raw.len() - raw.trim_start().len()];
            if lead.contains('\t') {
                return Err(syntax(no, "tabs are not allowed for indentation"));
            }
            let stripped = strip_comment(raw);
            let trimmed = stripped.trim_end();
            if trimmed.trim().is_empty() {
                continue;
            }
            let indent = trimmed.len() - trimmed.trim_start().len();
            lines.push(Line {
                no,
                indent,
                text: trimmed.trim_start().to_string(),
            });
        }
        if lines.is_empty() {
            return Err(syntax(1, "empty document"));
        }
        let mut pos = 0;
        let indent = lines[0].indent;
        let root = block(&lines, &mut pos, indent)?;
        if let Some(l) = lines.get(pos) {
            return Err(syntax(l.no, "unexpected indentation"));
        }
        Ok(root)
    }

    /// The text before a `#` comment (outside quotes, after a blank or at
    /// the start).
    fn strip_comment(line: &str) -> &str {
        let mut quote: Option<char> = None;
        let mut prev = ' ';
        for (i, c) in line.char_indices() {
            match quote {
                Some(q) if c == q => quote = None,
                Some(_) => {}
                None if c == '"' || c == '\'' => quote = Some(c),
                None if c == '#' && prev.is_whitespace() => return &line[..i],
                None => {}
            }
            prev = c;
        }
        line
    }

    fn is_item(text: &str) -> bool {
        text == "-" || text.starts_with("- ")
    }

    /// A block mapping or sequence whose entries sit at `indent`.
    fn block(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, OpenCvError> {
        if is_item(&lines[*pos].text) {
            sequence(lines, pos, indent)
        } else {
            mapping(lines, pos, indent)
        }
    }

    fn sequence(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, OpenCvError> {
        let mut items = Vec::new();
        while let Some(l) = lines.get(*pos) {
            if l.indent != indent || !is_item(&l.text) {
                break;
            }
            let rest = l.text[1..].trim_start();
            let no = l.no;
            *pos += 1;
            if rest.contains(": ") || rest.ends_with(':') {
                // A mapping item: its first entry is on the dash's line.
                let inner = indent + (l.text.len() - rest.len());
                let (key, value) = split_key(rest, no)?;
                let mut entries = vec![(key, value_of(value, lines, pos, inner, no)?)];
                if let Some(Node::Map(more)) = lines
                    .get(*pos)
                    .filter(|n| n.indent == inner && !is_item(&n.text))
                    .map(|_| mapping(lines, pos, inner))
                    .transpose()?
                {
                    entries.extend(more);
                }
                items.push(Node::Map(entries));
            } else {
                items.push(value_of(rest, lines, pos, indent, no)?);
            }
        }
        Ok(Node::Seq(items))
    }

    fn mapping(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Node, OpenCvError> {
        let mut entries = Vec::new();
        while let Some(l) = lines.get(*pos) {
            if l.indent < indent {
                break;
            }
            if l.indent > indent {
                return Err(syntax(l.no, "unexpected indentation"));
            }
            if is_item(&l.text) {
                break;
            }
            let no = l.no;
            let (key, rest) = split_key(&l.text, no)?;
            *pos += 1;
            let value = value_of(rest, lines, pos, indent, no)?;
            entries.push((key, value));
        }
        Ok(Node::Map(entries))
    }

    /// Splits `key: value` (the colon followed by a blank or the end).
    fn split_key(text: &str, no: usize) -> Result<(String, &str), OpenCvError> {
        let bytes = text.as_bytes();
        let mut quote: Option<u8> = None;
        for (i, &b) in bytes.iter().enumerate() {
            match quote {
                Some(q) if b == q => quote = None,
                Some(_) => {}
                None if b == b'"' || b == b'\'' => quote = Some(b),
                None if b == b':' && bytes.get(i + 1).is_none_or(|n| *n == b' ') => {
                    let key = unquote(text[..i].trim());
                    return Ok((key, text[i + 1..].trim()));
                }
                None => {}
            }
        }
        Err(syntax(no, format!("expected `key: value`, got {text:?}")))
    }

    /// The value after a key: a nested block, a flow collection (maybe over
    /// several lines), or a scalar. Tags are dropped.
    fn value_of(
        rest: &str,
        lines: &[Line],
        pos: &mut usize,
        indent: usize,
        no: usize,
    ) -> Result<Node, OpenCvError> {
        let mut rest = rest.trim();
        if rest.starts_with('!') {
            rest = rest.split_once(' ').map_or("", |(_, r)| r.trim());
        }
        if rest.is_empty() {
            return match lines.get(*pos) {
                Some(n) if n.indent > indent || (n.indent == indent && is_item(&n.text)) => {
                    let child = n.indent;
                    block(lines, pos, child)
                }
                _ => Ok(Node::Scalar(String::new())),
            };
        }
        if rest.starts_with('[') || rest.starts_with('{') {
            let mut text = rest.to_string();
            while !balanced(&text) {
                let Some(n) = lines.get(*pos) else {
                    return Err(syntax(no, "unclosed flow collection"));
                };
                text.push(' ');
                text.push_str(&n.text);
                *pos += 1;
            }
            let mut flow = Flow {
                chars: text.chars().collect(),
                at: 0,
                no,
            };
            let node = flow.value()?;
            flow.blanks();
            if flow.at != flow.chars.len() {
                return Err(syntax(no, "text after a flow collection"));
            }
            return Ok(node);
        }
        Ok(Node::Scalar(unquote(rest)))
    }

    fn balanced(text: &str) -> bool {
        let mut depth = 0i32;
        let mut quote: Option<char> = None;
        for c in text.chars() {
            match quote {
                Some(q) if c == q => quote = None,
                Some(_) => {}
                None => match c {
                    '"' | '\'' => quote = Some(c),
                    '[' | '{' => depth += 1,
                    ']' | '}' => depth -= 1,
                    _ => {}
                },
            }
        }
        depth <= 0
    }

    fn unquote(s: &str) -> String {
        let s = s.trim();
        for q in ['"', '\''] {
            if s.len() >= 2 && s.starts_with(q) && s.ends_with(q) {
                return s[1..s.len() - 1].to_string();
            }
        }
        s.to_string()
    }

    /// A flow collection `[a, b]`, `{k: v}`, nested.
    struct Flow {
        chars: Vec<char>,
        at: usize,
        no: usize,
    }

    impl Flow {
        fn blanks(&mut self) {
            while self.chars.get(self.at).is_some_and(|c| c.is_whitespace()) {
                self.at += 1;
            }
        }

        fn peek(&mut self) -> Option<char> {
            self.blanks();
            self.chars.get(self.at).copied()
        }

        fn value(&mut self) -> Result<Node, OpenCvError> {
            match self.peek() {
                Some('[') => {
                    self.at += 1;
                    let mut items = Vec::new();
                    loop {
                        if self.peek() == Some(']') {
                            self.at += 1;
                            return Ok(Node::Seq(items));
                        }
                        items.push(self.value()?);
                        match self.peek() {
                            Some(',') => self.at += 1,
                            Some(']') => {}
                            _ => return Err(syntax(self.no, "expected `,` or `]`")),
                        }
                    }
                }
                Some('{') => {
                    self.at += 1;
                    let mut entries = Vec::new();
                    loop {
                        if self.peek() == Some('}') {
                            self.at += 1;
                            return Ok(Node::Map(entries));
                        }
                        let key = self.scalar(true);
                        if self.peek() != Some(':') {
                            return Err(syntax(self.no, "expected `:` in a flow mapping"));
                        }
                        self.at += 1;
                        let value = self.value()?;
                        entries.push((key, value));
                        match self.peek() {
                            Some(',') => self.at += 1,
                            Some('}') => {}
                            _ => return Err(syntax(self.no, "expected `,` or `}`")),
                        }
                    }
                }
                Some(_) => Ok(Node::Scalar(self.scalar(false))),
                None => Err(syntax(self.no, "unexpected end of a flow collection")),
            }
        }

        /// A scalar up to `,`, `]`, `}` (and `:` for a key).
        fn scalar(&mut self, key: bool) -> String {
            self.blanks();
            if let Some(q @ ('"' | '\'')) = self.chars.get(self.at).copied() {
                self.at += 1;
                let start = self.at;
                while self.chars.get(self.at).is_some_and(|c| *c != q) {
                    self.at += 1;
                }
                let s: String = self.chars[start..self.at].iter().collect();
                self.at = (self.at + 1).min(self.chars.len());
                return s;
            }
            let start = self.at;
            while let Some(&c) = self.chars.get(self.at) {
                if c == ',' || c == ']' || c == '}' || (key && c == ':') {
                    break;
                }
                self.at += 1;
            }
            self.chars[start..self.at]
                .iter()
                .collect::<String>()
                .trim()
                .to_string()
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
        check_error(
            &YAML.replace("   cols: 3\n", "  cols: 3\n"),
            "line 14: unexpected indentation",
        );
        check_error(&YAML.replace("0., 1. ]", "0., 1. "), "line 16: unclosed");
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

//! One document tree for YAML and JSON calibration files, with getters that name the file and
//! the key in their errors.

use crate::linalg::Mat3;
use crate::CalibError;
use std::path::{Path, PathBuf};
use yaml_rust2::Yaml;

/// A parsed value.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Node {
    Null,
    Bool(bool),
    Num(f64),
    Str(String),
    Seq(Vec<Node>),
    Map(Vec<(String, Node)>),
}

impl Node {
    fn kind(&self) -> &'static str {
        match self {
            Node::Null => "null",
            Node::Bool(_) => "a boolean",
            Node::Num(_) => "a number",
            Node::Str(_) => "a string",
            Node::Seq(_) => "a sequence",
            Node::Map(_) => "a mapping",
        }
    }

    pub(crate) fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }
}

/// YAML's special floats and plain decimal text (OpenCV writes `1.`, `.Nan`, `-.Inf`).
fn parse_number(text: &str) -> Option<f64> {
    match text.trim() {
        ".nan" | ".NaN" | ".NAN" | ".Nan" => Some(f64::NAN),
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => Some(f64::NEG_INFINITY),
        t => t.parse().ok(),
    }
}

fn from_yaml(y: &Yaml) -> Node {
    match y {
        Yaml::Real(s) => parse_number(s).map(Node::Num).unwrap_or_else(|| Node::Str(s.clone())),
        Yaml::Integer(i) => Node::Num(*i as f64),
        Yaml::String(s) => Node::Str(s.clone()),
        Yaml::Boolean(b) => Node::Bool(*b),
        Yaml::Array(a) => Node::Seq(a.iter().map(from_yaml).collect()),
        Yaml::Hash(h) => Node::Map(
            h.iter()
                .map(|(k, v)| {
                    let key = match k {
                        Yaml::String(s) | Yaml::Real(s) => s.clone(),
                        Yaml::Integer(i) => i.to_string(),
                        Yaml::Boolean(b) => b.to_string(),
                        _ => String::new(),
                    };
                    (key, from_yaml(v))
                })
                .collect(),
        ),
        Yaml::Alias(_) | Yaml::Null | Yaml::BadValue => Node::Null,
    }
}

fn from_json(v: &serde_json::Value) -> Node {
    use serde_json::Value;
    match v {
        Value::Null => Node::Null,
        Value::Bool(b) => Node::Bool(*b),
        Value::Number(n) => n.as_f64().map(Node::Num).unwrap_or(Node::Null),
        Value::String(s) => Node::Str(s.clone()),
        Value::Array(a) => Node::Seq(a.iter().map(from_json).collect()),
        Value::Object(o) => Node::Map(o.iter().map(|(k, v)| (k.clone(), from_json(v))).collect()),
    }
}

/// The text of a YAML file that OpenCV's `FileStorage` wrote, made standard YAML: its first line
/// `%YAML:1.0` (not a valid directive) and the `!!opencv-matrix` tags go (the tagged mappings are
/// read by their keys).
fn standard_yaml(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        if line.trim_start().starts_with("%YAML") {
            continue;
        }
        out.push_str(&line.replace("!!opencv-matrix", "").replace("!!opencv-nd-matrix", ""));
        out.push('\n');
    }
    out
}

/// A parsed calibration document and its file, for errors.
pub(crate) struct Document {
    pub path: PathBuf,
    pub root: Node,
}

impl Document {
    /// Reads `path` as JSON (if it starts with `{`) or YAML.
    pub(crate) fn read(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| CalibError::Io { path: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    pub(crate) fn parse(path: &Path, text: &str) -> Result<Self, CalibError> {
        let syntax = |message: String| CalibError::Syntax { path: path.to_path_buf(), message };
        let root = if text.trim_start().starts_with('{') {
            let v: serde_json::Value =
                serde_json::from_str(text).map_err(|e| syntax(format!("JSON: {e}")))?;
            from_json(&v)
        } else {
            let docs = yaml_rust2::YamlLoader::load_from_str(&standard_yaml(text))
                .map_err(|e| syntax(format!("YAML: {e}")))?;
            docs.first().map(from_yaml).unwrap_or(Node::Null)
        };
        if !matches!(root, Node::Map(_)) {
            return Err(syntax(format!("expected a mapping of keys at the top, got {}", root.kind())));
        }
        Ok(Self { path: path.to_path_buf(), root })
    }

    /// The first of `keys` present, with the key found.
    pub(crate) fn find(&self, keys: &[&'static str]) -> Option<(&'static str, &Node)> {
        keys.iter().find_map(|k| self.root.get(k).map(|v| (*k, v)))
    }

    /// The first of `keys` present; a missing-key error naming the first spelling otherwise.
    pub(crate) fn require(&self, keys: &[&'static str]) -> Result<(&'static str, &Node), CalibError> {
        self.find(keys).ok_or_else(|| self.missing(keys[0]))
    }

    pub(crate) fn missing(&self, key: &str) -> CalibError {
        CalibError::MissingKey { path: self.path.clone(), key: key.to_string() }
    }

    pub(crate) fn bad(&self, key: &str, message: impl Into<String>) -> CalibError {
        CalibError::BadValue { path: self.path.clone(), key: key.to_string(), message: message.into() }
    }

    pub(crate) fn number(&self, key: &str, node: &Node) -> Result<f64, CalibError> {
        match node {
            Node::Num(v) => Ok(*v),
            Node::Str(s) => {
                parse_number(s).ok_or_else(|| self.bad(key, format!("expected a number, got {s:?}")))
            }
            other => Err(self.bad(key, format!("expected a number, got {}", other.kind()))),
        }
    }

    /// A non-negative whole number (an image size).
    pub(crate) fn count(&self, key: &str, node: &Node) -> Result<usize, CalibError> {
        let v = self.number(key, node)?;
        if !(v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 1e9) {
            return Err(self.bad(key, format!("expected a whole number of pixels, got {v}")));
        }
        Ok(v as usize)
    }

    /// A matrix: an OpenCV matrix (`rows`, `cols`, `data`), a ROS matrix (the same keys), a flat
    /// sequence of numbers, or a sequence of rows. Returns `(rows, cols, values row-major)`.
    pub(crate) fn matrix(&self, key: &str, node: &Node) -> Result<(usize, usize, Vec<f64>), CalibError> {
        let numbers = |seq: &[Node]| -> Result<Vec<f64>, CalibError> {
            seq.iter().map(|n| self.number(key, n)).collect()
        };
        match node {
            Node::Map(_) => {
                let field = |name: &str| node.get(name).ok_or_else(|| self.missing(&format!("{key}.{name}")));
                let rows = self.count(&format!("{key}.rows"), field("rows")?)?;
                let cols = self.count(&format!("{key}.cols"), field("cols")?)?;
                let data = match field("data")? {
                    Node::Seq(seq) => numbers(seq)?,
                    Node::Num(v) => vec![*v],
                    other => {
                        return Err(self.bad(
                            &format!("{key}.data"),
                            format!("expected a sequence, got {}", other.kind()),
                        ))
                    }
                };
                if data.len() != rows * cols {
                    return Err(CalibError::MatrixShape {
                        path: self.path.clone(),
                        key: key.to_string(),
                        expected: format!("{rows}×{cols} = {} values (rows × cols)", rows * cols),
                        got: format!("{} values in data", data.len()),
                    });
                }
                Ok((rows, cols, data))
            }
            Node::Seq(seq) if seq.iter().all(|n| matches!(n, Node::Seq(_))) && !seq.is_empty() => {
                let mut data = Vec::new();
                let mut cols = None;
                for row in seq {
                    let Node::Seq(row) = row else { continue };
                    if *cols.get_or_insert(row.len()) != row.len() {
                        return Err(self.bad(key, "rows of different lengths"));
                    }
                    data.extend(numbers(row)?);
                }
                Ok((seq.len(), cols.unwrap_or(0), data))
            }
            Node::Seq(seq) => Ok((1, seq.len(), numbers(seq)?)),
            other => Err(self.bad(key, format!("expected a matrix, got {}", other.kind()))),
        }
    }

    /// A matrix of exactly `rows × cols` (a flat list of that many values is accepted too).
    pub(crate) fn fixed_matrix(
        &self,
        key: &str,
        node: &Node,
        rows: usize,
        cols: usize,
    ) -> Result<Vec<f64>, CalibError> {
        let (r, c, data) = self.matrix(key, node)?;
        if (r, c) != (rows, cols) && !(r == 1 && c == rows * cols) {
            return Err(CalibError::MatrixShape {
                path: self.path.clone(),
                key: key.to_string(),
                expected: format!("a {rows}×{cols} matrix"),
                got: format!("{r}×{c}"),
            });
        }
        Ok(data)
    }

    pub(crate) fn mat3(&self, key: &str, node: &Node) -> Result<Mat3, CalibError> {
        let d = self.fixed_matrix(key, node, 3, 3)?;
        Ok([[d[0], d[1], d[2]], [d[3], d[4], d[5]], [d[6], d[7], d[8]]])
    }

    /// A vector of exactly `len` values (`expected` describes it in the error).
    pub(crate) fn vector_of(
        &self,
        key: &str,
        node: &Node,
        len: usize,
        expected: &str,
    ) -> Result<Vec<f64>, CalibError> {
        let v = self.vector(key, node)?;
        if v.len() != len {
            return Err(CalibError::MatrixShape {
                path: self.path.clone(),
                key: key.to_string(),
                expected: expected.to_string(),
                got: format!("{} values", v.len()),
            });
        }
        Ok(v)
    }

    /// A vector: a matrix with one row or one column.
    pub(crate) fn vector(&self, key: &str, node: &Node) -> Result<Vec<f64>, CalibError> {
        let (r, c, data) = self.matrix(key, node)?;
        if r != 1 && c != 1 && r * c != 0 {
            return Err(CalibError::MatrixShape {
                path: self.path.clone(),
                key: key.to_string(),
                expected: "a vector (one row or one column)".into(),
                got: format!("{r}×{c}"),
            });
        }
        Ok(data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opencv_yaml_header_and_tags_are_accepted() {
        let text = "%YAML:1.0\n---\nK1: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n   data: [ 1., -2.5e-01,\n       .Nan, 4 ]\nn: 640\n";
        let doc = Document::parse(Path::new("a.yaml"), text).unwrap();
        let (r, c, d) = doc.matrix("K1", doc.root.get("K1").unwrap()).unwrap();
        assert_eq!((r, c), (2, 2));
        assert_eq!(d[0], 1.0);
        assert_eq!(d[1], -0.25);
        assert!(d[2].is_nan());
        assert_eq!(doc.count("n", doc.root.get("n").unwrap()).unwrap(), 640);
    }

    #[test]
    fn json_matrices_and_shapes_are_checked() {
        let text = r#"{"K": {"type_id": "opencv-matrix", "rows": 1, "cols": 3, "dt": "d", "data": [1, 2]},
                      "R": [[1, 0], [0, 1]], "v": [1, 2, 3], "s": "x"}"#;
        let doc = Document::parse(Path::new("a.json"), text).unwrap();
        let e = doc.matrix("K", doc.root.get("K").unwrap()).unwrap_err();
        assert!(matches!(e, CalibError::MatrixShape { .. }), "{e}");
        assert!(e.to_string().contains("a.json: key `K`"), "{e}");
        let e = doc.mat3("R", doc.root.get("R").unwrap()).unwrap_err();
        assert!(e.to_string().contains("3×3") && e.to_string().contains("2×2"), "{e}");
        assert_eq!(doc.vector("v", doc.root.get("v").unwrap()).unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(doc.number("s", doc.root.get("s").unwrap()).is_err());
        let e = doc.require(&["K1", "M1"]).unwrap_err();
        assert_eq!(e.to_string(), "a.json: missing key `K1`");
    }

    #[test]
    fn syntax_errors_and_non_mappings_are_refused() {
        assert!(matches!(Document::parse(Path::new("a"), "{oops"), Err(CalibError::Syntax { .. })));
        assert!(matches!(Document::parse(Path::new("a"), "a: [1, 2"), Err(CalibError::Syntax { .. })));
        assert!(matches!(Document::parse(Path::new("a"), "- 1\n- 2\n"), Err(CalibError::Syntax { .. })));
        assert!(matches!(Document::parse(Path::new("a"), ""), Err(CalibError::Syntax { .. })));
    }
}

//! Split files: which images of a dataset to evaluate.
//!
//! One image per line; blank lines and `#` comments are skipped; only the first
//! whitespace-separated field counts (so MonoDepth-style lists with a right path work); a path
//! is reduced to its file stem (`training/image_2/000012_10.png` → `000012_10`).

use crate::EvalError;
use std::path::Path;

/// Parses a split file's text into image names, in order, without duplicates.
pub fn parse_split(text: &str) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some(field) = line.split_whitespace().next() else { continue };
        let stem =
            Path::new(field).file_stem().map_or(field.to_string(), |s| s.to_string_lossy().into_owned());
        if !names.contains(&stem) {
            names.push(stem);
        }
    }
    names
}

/// Reads a split file ([`parse_split`]); an empty one is an error.
pub fn read_split(path: &Path) -> Result<Vec<String>, EvalError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| EvalError::File { path: path.to_path_buf(), source })?;
    let names = parse_split(&text);
    if names.is_empty() {
        return Err(EvalError::Config(format!("{}: the split file names no image", path.display())));
    }
    Ok(names)
}

/// Whether a sample called `sample_name` is the split's `wanted`: the same name, or the same
/// with KITTI's `_10` frame suffix (`000012` picks `000012_10`).
pub fn name_matches(sample_name: &str, wanted: &str) -> bool {
    sample_name == wanted || sample_name.strip_suffix("_10") == Some(wanted)
}

/// Indices of `wanted` among `frames` (names in dataset order, as [`name_matches`] compares);
/// names that match nothing are an error naming them.
pub fn indices_of(frames: &[String], wanted: &[String]) -> Result<Vec<usize>, EvalError> {
    let mut out = Vec::with_capacity(wanted.len());
    let mut missing = Vec::new();
    for w in wanted {
        match frames.iter().position(|f| name_matches(f, w)) {
            Some(i) => out.push(i),
            None => missing.push(w.as_str()),
        }
    }
    if !missing.is_empty() {
        let more = if missing.len() > 5 { format!(" and {} more", missing.len() - 5) } else { String::new() };
        return Err(EvalError::Config(format!(
            "the split names images the dataset does not have: {}{more}",
            missing[..missing.len().min(5)].join(", ")
        )));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_paths_and_comments() {
        let text = "# val\n000012\n\n training/image_2/000003_10.png  other\n000012 # again\nAloe\n";
        assert_eq!(parse_split(text), ["000012", "000003_10", "Aloe"]);
        assert!(name_matches("000012_10", "000012"));
        assert!(name_matches("Aloe", "Aloe"));
        assert!(!name_matches("000012_11", "000012"));
        let frames: Vec<String> = ["000001_10", "000003_10", "000012_10"].map(String::from).to_vec();
        assert_eq!(indices_of(&frames, &parse_split(text)[..2]).unwrap(), [2, 1]);
        let err = indices_of(&frames, &["000099".to_string()]).unwrap_err().to_string();
        assert!(err.contains("000099"), "{err}");
    }

    #[test]
    fn empty_split_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.txt");
        std::fs::write(&p, "# nothing\n\n").unwrap();
        assert!(read_split(&p).unwrap_err().to_string().contains("names no image"));
        assert!(read_split(&dir.path().join("missing.txt")).is_err());
    }
}

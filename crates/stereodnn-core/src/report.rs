//! Errors as people and scripts read them: one line with the whole cause chain.

/// `err` and its causes on one line, `a: b: c`, skipping a cause whose text the line already
/// holds (many library errors print their source in their own message). The CLI prints it after
/// `stereodnn: error:`; the Python package raises it as the exception's message.
pub fn error_line(err: &(dyn std::error::Error + 'static)) -> String {
    let mut line = String::new();
    let mut cause = Some(err);
    while let Some(c) = cause {
        let text = c.to_string().replace('\n', " ");
        let text = text.trim();
        if !text.is_empty() && !line.contains(text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(text);
        }
        cause = c.source();
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Wrap(&'static str, Option<Box<dyn std::error::Error + 'static>>);
    impl std::fmt::Display for Wrap {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }
    impl std::error::Error for Wrap {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref()
        }
    }

    #[test]
    fn causes_join_and_repeats_drop() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let err =
            Wrap("reading the calibration", Some(Box::new(Wrap("x.txt: No such file", Some(Box::new(io))))));
        assert_eq!(error_line(&err), "reading the calibration: x.txt: No such file");
        let err = Wrap("outer", Some(Box::new(Wrap("first\nsecond", None))));
        assert_eq!(error_line(&err), "outer: first second");
        assert_eq!(error_line(&Wrap("alone", None)), "alone");
    }
}

//! Progress bars on the terminal, in one style for every command and library loop.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` items prefixed `what`, with rate and ETA, drawn on stderr (hidden by indicatif
/// when stderr is not a terminal); `show` false gives a hidden bar that callers can still drive.
pub fn bar(len: u64, what: &str, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(
        "{prefix} [{elapsed_precise}] [{bar:30}] {pos}/{len} {per_sec} ETA {eta} {msg}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(what.to_string());
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hidden_bar_counts_without_drawing() {
        let b = bar(10, "t", false);
        b.inc(3);
        assert_eq!((b.position(), b.is_hidden()), (3, true));
        assert_eq!(bar(10, "t", true).length(), Some(10));
    }
}

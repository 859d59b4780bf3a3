//! Progress bars in one style for every subcommand (`stereodnn_io::progress`).

use indicatif::ProgressBar;

/// A bar over `len` items with rate and ETA, drawn on stderr (hidden when stderr is not a terminal).
pub fn bar(len: u64, what: &str) -> ProgressBar {
    stereodnn_io::progress::bar(len, what, true)
}

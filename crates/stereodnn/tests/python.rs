//! The Python package (issue 40): `pip install ./python` into `<repo>/.venv-python` (made by
//! `scripts/python_venv.sh --with-package`, with numpy, pytest and OpenCV from PyPI), then its
//! pytest suite `python/tests`, which compares the package with this build's `stereodnn` binary
//! (bit-equal maps, the same scores, the errors). Building the wheel compiles the runtime in
//! release mode the first time (a few minutes; later runs reuse `python/target`). If Python or
//! PyPI is not available, this test FAILS with the reason: it does not skip.

use std::path::Path;
use std::process::Command;

#[test]
fn the_python_package_passes_its_tests_against_this_binary() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let setup = Command::new("bash")
        .arg(repo.join("scripts/python_venv.sh"))
        .arg("--with-package")
        .output()
        .expect("running scripts/python_venv.sh");
    assert!(
        setup.status.success(),
        "scripts/python_venv.sh --with-package failed (needs python3 with venv and pip, PyPI, and a Rust \
         toolchain for maturin):\n{}",
        String::from_utf8_lossy(&setup.stderr)
    );
    let stdout = String::from_utf8_lossy(&setup.stdout);
    let python = stdout.lines().last().expect("the script prints the venv's python").trim().to_string();
    let run = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(repo.join("python/tests"))
        .env("STEREODNN_BIN", env!("CARGO_BIN_EXE_stereodnn"))
        .current_dir(&repo)
        .output()
        .expect("running pytest");
    let report = format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    println!("{report}");
    assert!(run.status.success(), "python/tests failed:\n{report}");
}

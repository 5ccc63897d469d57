//! The project venv's Python for the tests that compare against, or load into, Python.

use std::path::PathBuf;
use std::process::Command;

/// `$CARGO_MANIFEST_DIR/.venv/bin/python` (made by launch_scripts/setup.sh), or `$BAGGER_PYTHON`,
/// if it can `import {modules}`. Under CI (`CI=true`) a missing interpreter or module fails the
/// test instead of skipping it; elsewhere `test` is reported as skipped and `None` returned.
pub fn venv_python(modules: &str, test: &str) -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let py = std::env::var_os("BAGGER_PYTHON")
        .map(PathBuf::from)
        .unwrap_or(root.join(".venv/bin/python"));
    let out = Command::new(&py)
        .args(["-c", &format!("import {modules}")])
        .output();
    if out.as_ref().map(|o| o.status.success()).unwrap_or(false) {
        return Some(py);
    }
    let why = match &out {
        Ok(o) => String::from_utf8_lossy(&o.stderr).into_owned(),
        Err(e) => e.to_string(),
    };
    let ci = std::env::var("CI")
        .map(|v| v == "true" || v == "1")
        .unwrap_or(false);
    assert!(
        !ci,
        "CI=true but {} cannot import {modules}: {why} (run launch_scripts/setup.sh)",
        py.display()
    );
    eprintln!(
        "SKIPPED {test}: {} cannot import {modules}: {why}",
        py.display()
    );
    None
}

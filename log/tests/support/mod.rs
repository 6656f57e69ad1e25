//! What the log's tests share with the recorder's and the end-to-end tests' (bus/tests/recorder.rs
//! and hil-tests/src/lib.rs include this file).

/// Whether python3 with `modules` can run: their absence fails the test unless skips were
/// allowed by hand (`testkit::require`).
#[track_caller]
pub fn python_with(modules: &[&str]) -> bool {
    testkit::require_python(modules)
}

/// The standard output of `python3 -c script args...`, which must succeed.
pub fn python(script: &str, args: &[&str]) -> String {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

//! What the log's tests share with the recorder's and the end-to-end tests' (bus/tests/recorder.rs
//! and hil-tests/src/lib.rs include this file).

/// Whether python3 with `modules` can run; in CI (CI set) their absence is a failure.
pub fn python_with(modules: &[&str]) -> bool {
    let ok = std::process::Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "python3 with {modules:?} is required in CI (run-tests.sh installs the reference packages)"
        );
        eprintln!("skipping the independent check: python3 with {modules:?} not available (run-tests.sh installs it)");
    }
    ok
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

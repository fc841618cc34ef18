//! The standalone controller binary runs on its own and explains itself.

#[test]
fn controller_help_describes_the_process() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_controller"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("--scenario") && text.contains("--prefix") && text.contains("--tick"),
        "{text}"
    );
}

#[test]
fn controller_checks_the_built_in_scenario() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_controller"))
        .arg("--check")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

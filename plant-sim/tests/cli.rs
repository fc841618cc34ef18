//! The standalone plant binary runs on its own and explains itself.

#[test]
fn plant_sim_help_describes_the_process() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("--clock") && text.contains("--prefix"),
        "{text}"
    );
}

#[test]
fn plant_sim_checks_the_built_in_scenario() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .arg("--check")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

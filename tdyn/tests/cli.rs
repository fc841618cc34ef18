//! The tdyn command explains its subcommands.

#[test]
fn tdyn_help_lists_run() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tdyn"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("run"), "{text}");
}

//! Marks a build by a user other than root (`cfg(tdyn_not_root)`), so that the tests that
//! need root (tests/tests/permissions.rs creates a Unix user and runs a process as it) show
//! as ignored, with the reason, instead of passing without having run.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(tdyn_not_root)");
    println!("cargo::rerun-if-changed=build.rs");
    // The effective uid is the second field of the `Uid:` line.
    let root = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Uid:"))
                .and_then(|ids| ids.split_whitespace().nth(1).map(|e| e == "0"))
        })
        .unwrap_or(false);
    if !root {
        println!("cargo::rustc-cfg=tdyn_not_root");
    }
}

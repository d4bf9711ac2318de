//! Config errors and the command line.

use std::process::Command;

fn check_config(name: &str, text: &str) -> (i32, String) {
    let dir = crate::util::out_dir(&format!("cli_{name}"));
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let out = Command::new(system_tests::shakerd())
        .arg("check-config")
        .arg(&path)
        .output()
        .unwrap();
    let msg =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), msg)
}

#[test]
fn check_config_accepts_the_embedded_default() {
    let (code, msg) = check_config("ok.toml", daemon::config::EMBEDDED_DEFAULT);
    assert_eq!(code, 0, "{msg}");
}

#[test]
fn check_config_names_file_key_and_reason() {
    let (code, msg) = check_config("typo.toml", "[supervisor]\nsoft_start_rate = 1.0\n");
    assert_eq!(code, 2);
    assert!(
        msg.contains("typo.toml")
            && msg.contains("soft_start_rate")
            && msg.contains("unknown field"),
        "{msg}"
    );

    let (code, msg) = check_config("range.toml", "[limits]\namplitude_max_v = -1\n");
    assert_eq!(code, 2);
    assert!(
        msg.contains("range.toml") && msg.contains("limits.amplitude_max_v") && msg.contains("> 0"),
        "{msg}"
    );

    let (code, msg) = check_config("syntax.toml", "[control\nkp = 1\n");
    assert_eq!(code, 2);
    assert!(
        msg.contains("syntax.toml") && msg.contains("line 1"),
        "{msg}"
    );

    let bad_plant =
        daemon::config::EMBEDDED_DEFAULT.replace("samples_per_step = 5", "samples_per_step = 0");
    let (code, msg) = check_config("plant.toml", &bad_plant);
    assert_eq!(code, 2);
    assert!(msg.contains("plant.samples_per_step"), "{msg}");
}

#[test]
fn run_without_a_plant_fails_clearly() {
    let dir = crate::util::out_dir("cli_noplant");
    let path = dir.join("noplant.toml");
    std::fs::write(&path, "[control]\nsetpoint = 2.0\n").unwrap();
    let out = Command::new(system_tests::shakerd())
        .args(["run", "--duration", "1", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("[plant]"));
}

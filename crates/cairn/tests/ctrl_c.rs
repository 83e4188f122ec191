//! Ctrl-C: `cairn reconstruct` stops at the next consistent point with exit status 130, the database keeps
//! every image it finished (each with its camera), and a rerun does the rest.

#![cfg(unix)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn images_in(db: &std::path::Path) -> i64 {
    let Ok(conn) =
        rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
    else {
        return 0;
    };
    conn.query_row("SELECT COUNT(*) FROM images", [], |r| r.get(0))
        .unwrap_or(0)
}

#[test]
fn ctrl_c_stops_reconstruct_cleanly_and_a_rerun_resumes() {
    let Some(images) = cairn_testkit::data::dataset("middlebury-templeRing") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let args = |out: &std::path::Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_cairn"));
        c.args(["-q", "reconstruct", "--images"])
            .arg(&images)
            .arg("--out")
            .arg(out)
            .args([
                "--camera-model",
                "PINHOLE",
                "--camera-params",
                "1520.4,1525.9,302.32,246.87",
                "--single-camera",
            ]);
        c
    };
    let child = args(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Once extraction has written its first batch, press Ctrl-C.
    let db = out.join("database.db");
    let t0 = Instant::now();
    while images_in(&db) == 0 && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted during"), "{stderr}");
    let kept = images_in(&db);
    assert!((1..47).contains(&kept), "{kept} images kept");
    let conn = rusqlite::Connection::open(&db).unwrap();
    let cameras: i64 = conn
        .query_row("SELECT COUNT(*) FROM cameras", [], |r| r.get(0))
        .unwrap();
    assert_eq!(cameras, 1, "one shared camera");
    drop(conn);
    let rerun = args(&out).output().unwrap();
    assert!(
        rerun.status.success(),
        "{}",
        String::from_utf8_lossy(&rerun.stderr)
    );
    assert_eq!(images_in(&db), 47);
    assert!(out.join("sparse/0/cameras.bin").is_file());
}

//! `cairn features` and `cairn match` as a user runs them: three templeRing images with bad files beside
//! them, and databases that are not COLMAP's.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cairn_testkit::data::dataset;

fn cairn(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .expect("runs")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The number in `summary` just before `what` (e.g. "3 images").
fn count(summary: &str, what: &str) -> usize {
    let at = summary
        .find(&format!(" {what}"))
        .unwrap_or_else(|| panic!("no '{what}' in {summary}"));
    summary[..at]
        .rsplit(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before '{what}' in {summary}"))
}

/// Three templeRing images, or `None` (the test is skipped) when the data is absent.
fn temple_folder(dir: &Path) -> Option<PathBuf> {
    let src = dataset("middlebury-templeRing")?;
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for n in ["templeR0001.png", "templeR0002.png", "templeR0003.png"] {
        std::fs::copy(src.join(n), images.join(n)).unwrap();
    }
    Some(images)
}

#[test]
fn features_then_match_on_three_images_with_bad_files_beside_them() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(images) = temple_folder(tmp.path()) else {
        eprintln!("skipped: middlebury-templeRing is not in the data folder");
        return;
    };
    let good = std::fs::read(images.join("templeR0001.png")).unwrap();
    std::fs::write(images.join("b_truncated.png"), &good[..good.len() / 3]).unwrap();
    std::fs::write(images.join("c_empty.png"), b"").unwrap();
    std::fs::write(images.join("notes.txt"), b"not an image").unwrap();
    image::GrayImage::new(1, 1)
        .save(images.join("d_tiny.png"))
        .unwrap();
    let db = tmp.path().join("db.db");
    let debug = tmp.path().join("debug");

    let o = cairn(&[
        &"features",
        &"--images",
        &images,
        &"--database",
        &db,
        &"--debug-dir",
        &debug,
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    for name in ["b_truncated.png", "c_empty.png", "d_tiny.png", "notes.txt"] {
        assert!(err.contains(name), "no message names {name}: {err}");
    }
    let summary = out.lines().find(|l| l.starts_with("features:")).unwrap();
    assert_eq!(count(summary, "images"), 3, "{summary}");
    assert_eq!(count(summary, "unreadable"), 3, "{summary}");
    assert_eq!(count(summary, "not images"), 1, "{summary}");
    assert!(count(summary, "keypoints") > 3 * 300, "{summary}");
    assert!(debug.join("templeR0002.png.keypoints.png").is_file());

    // Run again: the images already in the database are left as they are.
    let o = cairn(&[&"features", &"--images", &images, &"--database", &db]);
    let (out, _) = text(&o);
    assert!(o.status.success());
    assert_eq!(count(&out, "already in the database"), 3, "{out}");

    let o = cairn(&[
        &"match",
        &"--database",
        &db,
        &"--exhaustive",
        &"--debug-dir",
        &debug,
        &"--images",
        &images,
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let summary = out.lines().find(|l| l.starts_with("match:")).unwrap();
    assert_eq!(count(summary, "images"), 3, "{summary}");
    assert_eq!(count(summary, "pairs"), 3, "{summary}");
    // Neighbouring views of the temple verify.
    assert!(count(summary, "verified pairs") >= 2, "{summary}");
    assert!(count(summary, "inlier matches") > 100, "{summary}");
    let drawn = std::fs::read_dir(&debug)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".matches.png")
        })
        .count();
    assert!(drawn >= 2, "{drawn} match drawings");

    // A pair list and sequential matching select what they say.
    let list = tmp.path().join("pairs.txt");
    std::fs::write(&list, "# one pair\ntempleR0001.png templeR0003.png\n").unwrap();
    let o = cairn(&[&"match", &"--database", &db, &"--pairs", &list]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert_eq!(count(&out, "pairs"), 1, "{out}");
    let o = cairn(&[&"match", &"--database", &db, &"--sequential", &"1"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert_eq!(count(&out, "pairs"), 2, "{out}");
    // Only one selection at a time.
    let o = cairn(&[
        &"match",
        &"--database",
        &db,
        &"--exhaustive",
        &"--sequential",
        &"2",
    ]);
    assert!(!o.status.success());
}

#[test]
fn a_database_that_is_not_colmaps_is_refused_and_left_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    image::GrayImage::from_fn(64, 64, |x, y| {
        image::Luma([((x / 8 + y / 8) % 2 * 200) as u8])
    })
    .save(images.join("a.png"))
    .unwrap();

    let other = tmp.path().join("other.db");
    {
        let c = rusqlite::Connection::open(&other).unwrap();
        c.execute_batch("CREATE TABLE notes (id INTEGER PRIMARY KEY, body TEXT); INSERT INTO notes VALUES (1, 'mine');")
            .unwrap();
    }
    let text_file = tmp.path().join("text.db");
    std::fs::write(&text_file, b"just some text, not SQLite at all\n").unwrap();

    for db in [&other, &text_file] {
        let before = std::fs::read(db).unwrap();
        for args in [
            vec![
                "features".as_ref(),
                "--images".as_ref(),
                images.as_os_str(),
                "--database".as_ref(),
                db.as_os_str(),
            ],
            vec!["match".as_ref(), "--database".as_ref(), db.as_os_str()],
        ] {
            let o = Command::new(env!("CARGO_BIN_EXE_cairn"))
                .args(&args)
                .output()
                .unwrap();
            let (out, err) = text(&o);
            assert!(!o.status.success(), "{out}\n{err}");
            assert!(
                err.contains(&*db.to_string_lossy()) && err.contains("not a COLMAP database"),
                "{err}"
            );
            assert_eq!(
                std::fs::read(db).unwrap(),
                before,
                "{} was changed",
                db.display()
            );
        }
    }

    // A folder with no readable image is an error that says so.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("x.png"), b"").unwrap();
    let o = cairn(&[
        &"features",
        &"--images",
        &empty,
        &"--database",
        &tmp.path().join("new.db"),
    ]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("x.png"), "{err}");
}

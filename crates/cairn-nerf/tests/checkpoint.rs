use cairn_nerf::{Checkpoint, NerfConfig, NerfModel, VanillaConfig};

fn small() -> NerfModel<cairn_nerf::VanillaField> {
    NerfModel::vanilla(NerfConfig {
        field: VanillaConfig {
            width: 8,
            ..VanillaConfig::default()
        },
        ..NerfConfig::default()
    })
    .unwrap()
}

fn checkpoint() -> Checkpoint {
    let m = small();
    let n = m.num_params();
    Checkpoint {
        config: m.config.clone(),
        params: m.params.clone(),
        adam: cairn_nerf::AdamState {
            m: vec![0.5; n],
            v: vec![0.25; n],
            step: 42,
        },
        elapsed_s: 12.5,
        occupancy: Some(vec![0.0, 0.25, 3.5]),
    }
}

#[test]
fn round_trip() {
    let ck = checkpoint();
    let back = Checkpoint::from_bytes(&ck.to_bytes().unwrap()).unwrap();
    assert_eq!(back, ck);
}

#[test]
fn truncated_or_corrupt_is_refused() {
    let bytes = checkpoint().to_bytes().unwrap();
    for cut in [0, 7, 20, bytes.len() / 2, bytes.len() - 1] {
        let err = Checkpoint::from_bytes(&bytes[..cut])
            .unwrap_err()
            .to_string();
        assert!(err.contains("checkpoint"), "{err}");
    }
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    let err = Checkpoint::from_bytes(&flipped).unwrap_err().to_string();
    assert!(err.contains("checksum"), "{err}");
}

#[test]
fn another_model_is_refused() {
    let ck = checkpoint();
    let other = NerfModel::vanilla(NerfConfig {
        field: VanillaConfig {
            width: 16,
            ..VanillaConfig::default()
        },
        ..NerfConfig::default()
    })
    .unwrap();
    let err = ck
        .check_compatible(&other.config, other.num_params())
        .unwrap_err()
        .to_string();
    assert!(err.contains("config"), "{err}");
    let m = small();
    ck.check_compatible(&m.config, m.num_params()).unwrap();
}

/// Configs as checkpoints before the model kind was an enum and the worker count a field stored them:
/// the kind by name, no `workers` (0: one per thread, as those runs had).
#[test]
fn configs_of_older_checkpoints_still_read() {
    let hash: NerfConfig = serde_json::from_str(r#"{"model": "hash", "n_coarse": 32}"#).unwrap();
    assert_eq!(hash.model, cairn_nerf::ModelKind::Hash);
    assert_eq!((hash.n_coarse, hash.workers), (32, 0));
    // The oldest have no model: they are vanilla.
    let oldest: NerfConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(oldest.model, cairn_nerf::ModelKind::Vanilla);
    let bad = serde_json::from_str::<NerfConfig>(r#"{"model": "nosuch"}"#);
    assert!(bad.is_err());
    let err = "nosuch"
        .parse::<cairn_nerf::ModelKind>()
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("unknown model `nosuch`") && err.contains("hash"),
        "{err}"
    );
}

/// A file that is not a checkpoint is refused with its name.
#[test]
fn read_file_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.bin");
    std::fs::write(&path, b"not a checkpoint").unwrap();
    let err = Checkpoint::read_file(&path).unwrap_err().to_string();
    assert!(err.contains("bad.bin") && err.contains("CAIRNNRF"), "{err}");
    checkpoint().write_file(&path).unwrap();
    assert_eq!(Checkpoint::read_file(&path).unwrap(), checkpoint());
}

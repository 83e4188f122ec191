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

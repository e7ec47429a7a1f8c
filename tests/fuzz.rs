//! Property-based fuzzing of every reader of user files (cargo-fuzz needs a nightly toolchain,
//! which this machine cannot install; proptest runs the same idea on stable): each reader gets
//! byte-level mutations (flips, overwrites, truncations, insertions) of a valid file made here
//! from a synthetic sequence (the seed corpus), plus arbitrary text for the text formats. The
//! property: it returns a value or an error, never panics, and what it accepts keeps the format's
//! invariants. `PROPTEST_CASES` sets the cases per target (default 256 here; `.ci/run` uses the
//! default; the closing note gives a longer run).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use synchmr::io;
use synchmr::pipeline::Config;
use synchmr::synth::{Scenario, SynthOptions, generate};

/// The depth map at `png` (a depth PNG) as `.npy` bytes: the seed of the `.npy` reader.
fn npy_depth(png: &Path, work: &Path) -> Vec<u8> {
    let d = io::images::read_depth(png).expect("synthetic depth PNG");
    let npy = work.join("seed-depth.npy");
    io::images::write_depth(&npy, &d).expect("write npy");
    std::fs::read(&npy).expect("read npy")
}

/// The seed corpus: one valid file of each kind, from a small synthetic sequence and its run.
struct Seeds {
    work: PathBuf,
    tum: Vec<u8>,
    config: Vec<u8>,
    track: Vec<u8>,
    manifest: Vec<u8>,
    seq: PathBuf,
    depth: Vec<u8>,
    depth_png: Vec<u8>,
    mask: Vec<u8>,
    ply: Vec<u8>,
}

fn seeds() -> &'static Seeds {
    static SEEDS: OnceLock<Seeds> = OnceLock::new();
    SEEDS.get_or_init(|| {
        // Under the target's tmp folder (a static is never dropped, so a TempDir would stay).
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-seeds");
        let _ = std::fs::remove_dir_all(&root);
        let seq = root.join("seq");
        let mut o = SynthOptions::new(Scenario::Orbit, 5);
        (o.frames, o.width, o.height) = (8, 128, 96);
        generate(o, &seq, &|_, _| {}).expect("synth");
        let out = root.join("out");
        let bin = env!("CARGO_BIN_EXE_synchmr");
        let r = std::process::Command::new(bin)
            .arg("run")
            .arg(&seq)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run");
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let work = root.join("work");
        std::fs::create_dir_all(&work).expect("mkdir");
        Seeds {
            tum: read(&out.join("stages/slam/cameras.tum")),
            config: read(&out.join("config.toml")),
            track: read(&seq.join("priors/bodies_cam/person_00.npz")),
            manifest: read(&seq.join("sequence.json")),
            depth: npy_depth(&seq.join("priors/depth/000000.png"), &work),
            depth_png: read(&seq.join("priors/depth/000000.png")),
            mask: read(&seq.join("priors/masks/000000.png")),
            ply: read(&out.join("stages/scene/cloud.ply")),
            seq,
            work,
        }
    })
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
    /// Overwrite a run with a "dangerous" value (huge lengths, 0xff, NaN patterns).
    Splice(usize, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (
            any::<usize>(),
            prop_oneof![
                Just(vec![0xff; 8]),
                Just(vec![0; 8]),
                Just(f64::NAN.to_le_bytes().to_vec()),
                Just(u32::MAX.to_le_bytes().to_vec()),
                Just(b"NaN".to_vec())
            ]
        )
            .prop_map(|(i, v)| Mutation::Splice(i, v)),
    ]
}

fn mutate(seed: &[u8], ms: &[Mutation]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for m in ms {
        let n = v.len().max(1);
        match m {
            Mutation::Flip(i, b) => {
                if let Some(x) = v.get_mut(i % n) {
                    *x ^= b;
                }
            }
            Mutation::Set(i, b) => {
                if let Some(x) = v.get_mut(i % n) {
                    *x = *b;
                }
            }
            Mutation::Truncate(i) => v.truncate(i % n),
            Mutation::Insert(i, bytes) => {
                let at = (i % n).min(v.len());
                v.splice(at..at, bytes.iter().copied());
            }
            Mutation::Splice(i, bytes) => {
                let at = i % n;
                for (k, b) in bytes.iter().enumerate() {
                    if let Some(x) = v.get_mut(at + k) {
                        *x = *b;
                    }
                }
            }
        }
    }
    v
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    proptest::collection::vec(mutation(), 1..6)
}

/// A case's file in a folder of its own (parallel test threads do not share one), removed when
/// the case is done.
struct CaseFile(PathBuf);

impl CaseFile {
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for CaseFile {
    fn drop(&mut self) {
        if let Some(d) = self.0.parent() {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

fn file(name: &str, bytes: &[u8]) -> CaseFile {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let d = seeds()
        .work
        .join(N.fetch_add(1, Ordering::Relaxed).to_string());
    std::fs::create_dir_all(&d).expect("mkdir");
    let p = d.join(name);
    std::fs::write(&p, bytes).expect("write");
    CaseFile(p)
}

fn check_tum(text: &str) {
    if let Ok(t) = io::tum::parse_tum(text, Path::new("fuzz.tum")) {
        assert!(
            t.timestamps.windows(2).all(|w| w[0] < w[1]),
            "accepted timestamps that do not increase"
        );
        assert!(
            t.world_from_cam
                .iter()
                .all(|g| (g.rotation.length() - 1.0).abs() < 1e-6 && g.translation.is_finite()),
            "accepted a pose that is not finite or normalised"
        );
    }
}

fn check_config(text: &str) {
    if let Ok(c) = Config::from_sources(&[("fuzz.toml".into(), text.to_owned())], &[]) {
        assert!(
            c.validate().is_ok(),
            "accepted a config that does not validate"
        );
    }
}

/// The seeds themselves are valid: mutations start from files every reader accepts.
#[test]
fn the_seed_corpus_is_valid() {
    let s = seeds();
    io::tum::parse_tum(&String::from_utf8_lossy(&s.tum), Path::new("seed.tum")).expect("TUM seed");
    Config::from_sources(
        &[(
            "seed.toml".into(),
            String::from_utf8_lossy(&s.config).into_owned(),
        )],
        &[],
    )
    .expect("config seed");
    io::bodies::read_track(file("person_00.npz", &s.track).path(), 0).expect("track seed");
    io::images::read_depth(file("000000.npy", &s.depth).path()).expect("depth seed");
    io::images::read_depth(file("000000.png", &s.depth_png).path()).expect("depth PNG seed");
    io::images::read_instance_mask(file("000000.png", &s.mask).path()).expect("mask seed");
    io::ply::read_ply(file("cloud.ply", &s.ply).path()).expect("PLY seed");
    io::folders::Sequence::open(&s.seq).expect("manifest seed");
}

proptest! {
    #[test]
    fn tum_reader_on_mutated_trajectories(ms in mutations()) {
        check_tum(&String::from_utf8_lossy(&mutate(&seeds().tum, &ms)));
    }

    #[test]
    fn tum_reader_on_arbitrary_text(text in "[0-9eE+\\-. #,\\n\\tnaif]{0,300}") {
        check_tum(&text);
    }

    #[test]
    fn config_parser_on_mutated_configs(ms in mutations()) {
        check_config(&String::from_utf8_lossy(&mutate(&seeds().config, &ms)));
    }

    #[test]
    fn config_parser_on_arbitrary_tables(text in "(\\[[a-z._]{1,12}\\]\\n)?([a-z_.]{1,16} = (-?[0-9.e]{1,8}|\"[a-z-]{0,8}\"|true|\\[[0-9, \\[\\]]{0,12}\\])\\n){0,6}") {
        check_config(&text);
    }

    #[test]
    fn body_track_reader_on_mutated_npz(ms in mutations()) {
        let p = file("person_00.npz", &mutate(&seeds().track, &ms));
        if let Ok(t) = io::bodies::read_track(p.path(), 0) {
            prop_assert!(t.frame_ids.windows(2).all(|w| w[0] < w[1]));
            prop_assert_eq!(t.frame_ids.len(), t.params.len());
            prop_assert!(t.params.iter().all(|b| b.transl.is_finite() && b.global_orient.is_finite() && b.betas.iter().all(|x| x.is_finite())));
        }
    }

    #[test]
    fn depth_reader_on_mutated_npy(ms in mutations()) {
        let p = file("000000.npy", &mutate(&seeds().depth, &ms));
        if let Ok(d) = io::images::read_depth(p.path()) {
            prop_assert_eq!(d.data.len(), (d.width * d.height) as usize);
            prop_assert!(d.data.iter().all(|z| z.is_nan() || (z.is_finite() && *z >= 0.0)));
        }
    }

    #[test]
    fn depth_reader_on_mutated_depth_png(ms in mutations()) {
        let p = file("000000.png", &mutate(&seeds().depth_png, &ms));
        if let Ok(d) = io::images::read_depth(p.path()) {
            prop_assert_eq!(d.data.len(), (d.width * d.height) as usize);
            prop_assert!(d.data.iter().all(|z| z.is_nan() || (z.is_finite() && *z >= 0.0)));
        }
    }

    #[test]
    fn mask_reader_on_mutated_png(ms in mutations()) {
        let p = file("000000.png", &mutate(&seeds().mask, &ms));
        if let Ok(m) = io::images::read_instance_mask(p.path()) {
            prop_assert_eq!(m.0.data.len(), (m.0.width * m.0.height) as usize);
        }
    }

    #[test]
    fn ply_reader_on_mutated_clouds(ms in mutations()) {
        let p = file("cloud.ply", &mutate(&seeds().ply, &ms));
        if let Ok(c) = io::ply::read_ply(p.path()) {
            prop_assert_eq!(c.points.len(), c.rgb.len());
        }
    }

    #[test]
    fn sequence_manifest_on_mutations(ms in mutations()) {
        // A copy of the sequence's folder layout with the mutated manifest; frames are linked.
        let s = seeds();
        let p = file("sequence.json", &mutate(&s.manifest, &ms));
        let root = p.path().parent().expect("parent");
        std::os::unix::fs::symlink(s.seq.join("frames"), root.join("frames")).expect("symlink");
        if let Ok(seq) = io::folders::Sequence::open(root) {
            prop_assert!(seq.manifest.fps > 0.0 && seq.manifest.frame_count > 0);
        }
    }
}

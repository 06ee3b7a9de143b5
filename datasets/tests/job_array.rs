//! Preprocessing as a job array: synth and GAS parts into shared roots, `merge` checks and
//! joins them into what one whole run writes; grasp labels come from the cache.

mod common;

use std::path::Path;

use gasflow_datasets::Silent;
use gasflow_datasets::gas::shards::read_manifest;
use gasflow_datasets::gas::{GasConfig, Part, build, build_part, merge, part_manifest_name};
use gasflow_datasets::synth::label_cache::LabelCache;
use gasflow_datasets::synth::{SynthConfig, generate};

fn synth_config(scenes: u32) -> SynthConfig {
    let mut cfg = common::simple_kinds(scenes, 160, 90, 3, 16);
    cfg.labels.collision_samples = 400;
    cfg
}

fn gas_config() -> GasConfig {
    GasConfig {
        frame_step: 1,
        last_frame: 2,
        images_per_task: 2,
        min_area_fraction: 0.001,
        scenes_per_shard: 1,
        split: gasflow_datasets::gas::SplitRule::Fractions,
        ..GasConfig::default()
    }
}

fn part(s: &str) -> Part {
    s.parse().unwrap()
}

#[test]
fn parts_and_merge_equal_one_whole_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole_src, parts_src) = (tmp.path().join("whole"), tmp.path().join("parts"));
    let cache = LabelCache::new(tmp.path().join("cache"));
    let with_cache = |cfg: SynthConfig| SynthConfig {
        label_cache: Some(cache.clone()),
        ..cfg
    };
    generate(&with_cache(synth_config(4)), &whole_src, &Silent).unwrap();
    // Two synth parts into one root: scenes 0-1 and 2-3.
    for p in ["0/2", "1/2"] {
        let range = part(p).range(4);
        let cfg = SynthConfig {
            first_scene: range.start,
            scenes: range.end - range.start,
            ..with_cache(synth_config(4))
        };
        generate(&cfg, &parts_src, &Silent).unwrap();
    }
    for s in 0..4 {
        let rgb = |root: &Path| {
            std::fs::read(root.join(format!("scenes/scene_{s:04}/kinect/rgb/0002.png"))).unwrap()
        };
        assert_eq!(rgb(&whole_src), rgb(&parts_src), "scene {s}");
    }

    let whole = tmp.path().join("gas-whole");
    let want = build(&whole_src, &whole, &gas_config(), &Silent).unwrap();
    assert!(want.shards.len() >= 3, "{} shards", want.shards.len());
    // Three GAS parts into one shared directory; no manifest.json until the merge.
    let shared = tmp.path().join("gas-parts");
    for p in ["0/3", "1/3", "2/3"] {
        let pm = build_part(&parts_src, &shared, &gas_config(), part(p), &Silent).unwrap();
        assert_eq!(pm.plan.len(), want.shards.len());
    }
    assert!(!shared.join("manifest.json").exists());
    let got = merge(&[shared.clone()], &shared).unwrap();
    assert_eq!(got, want, "the merged manifest is the whole run's");
    assert_eq!(read_manifest(&shared).unwrap(), want);

    // Parts in separate directories are copied into --out.
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    build_part(&parts_src, &a, &gas_config(), part("0/2"), &Silent).unwrap();
    build_part(&parts_src, &b, &gas_config(), part("1/2"), &Silent).unwrap();
    let out = tmp.path().join("merged");
    let err = |dirs: &[std::path::PathBuf], out: &Path| merge(dirs, out).unwrap_err().to_string();
    let e = err(&[a.clone()], &out);
    assert!(
        e.contains("part 1 of 2 is missing") && e.contains("--part 1/2"),
        "{e}"
    );
    assert_eq!(merge(&[a.clone(), b.clone()], &out).unwrap(), want);
    for s in &want.shards {
        assert!(out.join(&s.name).is_file());
    }

    // A part twice, a shard changed after its part recorded it, parts of other settings.
    let e = err(&[a.clone(), a.clone(), b.clone()], &tmp.path().join("m2"));
    assert!(e.contains("part 0 is also in"), "{e}");
    let victim = b.join(&read_manifest(&out).unwrap().shards[1].name);
    let mut bytes = std::fs::read(&victim).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&victim, bytes).unwrap();
    let e = err(&[a.clone(), b.clone()], &tmp.path().join("m3"));
    assert!(
        e.contains("bytes differ") && e.contains("rebuild that part"),
        "{e}"
    );
    let c = tmp.path().join("c");
    let other = GasConfig {
        min_area_fraction: 0.01,
        ..gas_config()
    };
    build_part(&parts_src, &c, &other, part("1/2"), &Silent).unwrap();
    let e = err(&[a.clone(), c], &tmp.path().join("m4"));
    assert!(e.contains("other settings"), "{e}");
    let e = err(&[tmp.path().join("cache")], &tmp.path().join("m5"));
    assert!(e.contains("no part manifests"), "{e}");
    assert_eq!(part_manifest_name(part("2/3")), "manifest.part-2-of-3.json");
}

#[test]
fn part_arguments_and_shares() {
    assert_eq!(part("0/4").range(10), 0..2);
    assert_eq!(part("3/4").range(10), 7..10);
    let all: Vec<u32> = (0..3)
        .flat_map(|i| part(&format!("{i}/3")).range(200))
        .collect();
    assert_eq!(
        all,
        (0..200).collect::<Vec<_>>(),
        "the shares cover every scene once"
    );
    for bad in ["4/4", "1", "a/2", "0/0", "-1/2"] {
        let e = bad.parse::<Part>().unwrap_err();
        assert!(e.contains("count from 0"), "{bad}: {e}");
    }
}

#[test]
fn labels_come_from_the_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = LabelCache::new(tmp.path().join("cache"));
    let cfg = SynthConfig {
        label_cache: Some(cache.clone()),
        ..synth_config(1)
    };
    generate(&cfg, &tmp.path().join("one"), &Silent).unwrap();
    let cached: Vec<_> = std::fs::read_dir(cache.dir()).unwrap().collect();
    assert_eq!(cached.len(), 3, "one file per model");
    // Plant a marker in the cache: a second root must take the cache's file, not relabel.
    let label = |root: &str, id: u32| {
        tmp.path()
            .join(root)
            .join(format!("grasp_label/{id:03}_labels.npz"))
    };
    let planted = std::fs::read(label("one", 1)).unwrap();
    for entry in std::fs::read_dir(cache.dir()).unwrap() {
        std::fs::write(entry.unwrap().path(), &planted).unwrap();
    }
    generate(&cfg, &tmp.path().join("two"), &Silent).unwrap();
    for id in 0..3 {
        assert_eq!(
            std::fs::read(label("two", id)).unwrap(),
            planted,
            "model {id}"
        );
    }
    // Without the cache the labels are computed: model 0's are not the planted file.
    let fresh = SynthConfig {
        label_cache: None,
        ..cfg
    };
    generate(&fresh, &tmp.path().join("three"), &Silent).unwrap();
    assert!(std::fs::read(label("three", 0)).unwrap() != planted);
}

#[test]
fn a_resumed_build_rebuilds_shards_whose_scenes_moved() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    generate(&synth_config(4), &src, &Silent).unwrap();
    let out = tmp.path().join("gas");
    build(&src, &out, &gas_config(), &Silent).unwrap();
    // Two more scenes: the val and test shards now stand for scenes 4 and 5, not 2 and 3.
    let more = SynthConfig {
        first_scene: 4,
        scenes: 2,
        ..synth_config(4)
    };
    generate(&more, &src, &Silent).unwrap();
    let resumed = build(&src, &out, &gas_config(), &Silent).unwrap();
    let fresh = build(&src, &tmp.path().join("fresh"), &gas_config(), &Silent).unwrap();
    assert_eq!(resumed, fresh);
}

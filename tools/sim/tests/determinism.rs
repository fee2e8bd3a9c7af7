//! The same seed gives byte-identical datasets, whatever the number of threads.

mod common;

use graft_dataset::KittiWriter;
use graft_sim::Simulator;
use std::collections::BTreeMap;
use std::path::Path;

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for dir in std::fs::read_dir(root).unwrap() {
        let dir = dir.unwrap().path();
        for f in std::fs::read_dir(&dir).unwrap() {
            let f = f.unwrap().path();
            let key = f.strip_prefix(root).unwrap().display().to_string();
            out.insert(key, std::fs::read(&f).unwrap());
        }
    }
    out
}

fn write_with_threads(name: &str, seed: u64, threads: usize) -> BTreeMap<String, Vec<u8>> {
    let dir = common::temp_dir(name);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let sim = Simulator::new(common::small_config(seed)).unwrap();
        let writer = KittiWriter::create(&dir).unwrap();
        writer.write(&sim.render(5)).unwrap();
    });
    let out = files(&dir);
    std::fs::remove_dir_all(&dir).unwrap();
    out
}

#[test]
fn same_seed_same_bytes_on_any_thread_count() {
    let a = write_with_threads("det-a", 41, 1);
    let b = write_with_threads("det-b", 41, 3);
    assert_eq!(a.len(), 8, "{:?}", a.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(b.get(k) == Some(v), "{k} differs");
    }
    let c = write_with_threads("det-c", 42, 2);
    assert_ne!(a["image_2/000005.png"], c["image_2/000005.png"], "another seed is another scene");
}

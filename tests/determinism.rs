//! Results that do not depend on the CPU (docs/architecture.md, "Results that do not depend on
//! the CPU"): the quick profile's precompute gives the same artifacts, bit for bit, with every
//! build of the kernels this CPU runs (baseline x86-64, AVX2, AVX-512) and on one thread or
//! two.

use std::path::Path;
use std::process::Command;

fn cyclesafe(root: &Path, artifacts: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cyclesafe"));
    c.args(["--profile", "quick"])
        .args(["--set", &format!("artifacts.dir={:?}", artifacts.display().to_string())])
        .args(["--set", &format!("store.url={:?}", root.join("store.sqlite").display().to_string())])
        .args(args)
        .current_dir(root)
        .env_remove("CYCLESAFE_NO_AVX512")
        .env_remove("CYCLESAFE_NO_AVX2");
    c
}

/// The artifact set a precompute published in `artifacts` (its id names its folder), and the
/// sha256 of every artifact file outside it that holds numbers (sidecars hold timings).
fn made(artifacts: &Path) -> (String, Vec<(String, String)>) {
    let sets: Vec<String> = std::fs::read_dir(artifacts.join("sets"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(sets.len(), 1, "{sets:?}");
    let mut files: Vec<(String, String)> = std::fs::read_dir(artifacts)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "npy" || x == "onnx"))
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p.file_name().unwrap().to_string_lossy().into_owned(), cyclesafe::artifact::sha256_hex(&bytes))
        })
        .collect();
    files.sort();
    (sets[0].clone(), files)
}

#[test]
fn the_artifacts_are_the_same_bits_with_every_kernel_build_and_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let out = cyclesafe(root, &root.join("unused"), &["data", "ensure"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let kernels = cyclesafe::cpu::kernels();
    // The builds this CPU runs, each chosen by stepping down from the best.
    let mut variants: Vec<(&str, Vec<(&str, &str)>)> = vec![("baseline", vec![("CYCLESAFE_NO_AVX2", "1")])];
    if kernels != cyclesafe::cpu::Kernels::Baseline {
        variants.push(("AVX2", vec![("CYCLESAFE_NO_AVX512", "1")]));
    }
    if kernels == cyclesafe::cpu::Kernels::Avx512 {
        variants.push(("AVX-512", vec![]));
    }
    let mut results = Vec::new();
    for (name, env) in &variants {
        for threads in [1, 2] {
            let artifacts = root.join(format!("artifacts-{name}-{threads}"));
            let inner = cyclesafe(root, &artifacts, &["precompute"]);
            let mut command = if threads == 1 {
                // One core in the affinity mask: rayon's pool and the training runs see one.
                let mut c = Command::new("taskset");
                c.arg("-c").arg("0").arg(inner.get_program()).args(inner.get_args()).current_dir(root);
                c
            } else {
                inner
            };
            command.env_remove("CYCLESAFE_NO_AVX512").env_remove("CYCLESAFE_NO_AVX2").envs(env.iter().copied());
            let out = command.output().unwrap();
            assert!(out.status.success(), "{name}, {threads} thread(s): {}", String::from_utf8_lossy(&out.stderr));
            results.push((format!("{name}, {threads} thread(s)"), made(&artifacts)));
        }
    }
    let (first, reference) = &results[0];
    assert!(reference.1.len() >= 6, "{reference:?}");
    for (label, got) in &results[1..] {
        assert_eq!(got, reference, "{label} differs from {first}");
    }
}

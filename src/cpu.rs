//! Which vector instructions this CPU runs: the numerical kernels are compiled twice (the
//! build's baseline, and AVX-512) and pick one at run time.

/// The instruction set the kernels run with on this CPU, for benchmark reports.
pub fn kernel_instruction_set() -> &'static str {
    if wide_vectors_available() {
        "AVX-512"
    } else if cfg!(target_feature = "avx2") {
        "AVX2"
    } else {
        "baseline"
    }
}

/// Whether the CPU runs the AVX-512 builds of the kernels (`CYCLESAFE_NO_AVX512=1` says no,
/// for comparisons).
pub fn wide_vectors_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::OnceLock;
        static WIDE: OnceLock<bool> = OnceLock::new();
        *WIDE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("fma")
                && std::env::var_os("CYCLESAFE_NO_AVX512").is_none()
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

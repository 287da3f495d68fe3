//! Which vector instructions this CPU runs. The build targets plain x86-64 (it runs on any
//! 64-bit x86 CPU); the numerical kernels (the solver's stencil planes, Adam's update) are
//! compiled three times, for that baseline, for AVX2 + FMA and for AVX-512, and pick one at
//! run time. `CYCLESAFE_NO_AVX512=1` and `CYCLESAFE_NO_AVX2=1` step down, for comparisons.

/// A build of the kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernels {
    /// Plain x86-64 (SSE2).
    Baseline,
    /// AVX2 and FMA (x86-64-v3).
    Avx2,
    /// AVX-512 (F, VL, DQ, BW) with AVX2 and FMA.
    Avx512,
}

impl Kernels {
    /// The name in benchmark reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline => "baseline x86-64",
            Self::Avx2 => "AVX2",
            Self::Avx512 => "AVX-512",
        }
    }
}

/// The kernels this CPU runs, detected once.
pub fn kernels() -> Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        use std::sync::OnceLock;
        static KERNELS: OnceLock<Kernels> = OnceLock::new();
        *KERNELS.get_or_init(|| {
            // Set to anything but empty, `0` or `false`.
            let off =
                |name: &str| std::env::var_os(name).is_some_and(|v| !matches!(v.to_str(), Some("" | "0" | "false")));
            let avx2 = has!("avx2") && has!("fma") && !off("CYCLESAFE_NO_AVX2");
            let avx512 = avx2
                && has!("avx512f")
                && has!("avx512vl")
                && has!("avx512dq")
                && has!("avx512bw")
                && !off("CYCLESAFE_NO_AVX512");
            if avx512 {
                Kernels::Avx512
            } else if avx2 {
                Kernels::Avx2
            } else {
                Kernels::Baseline
            }
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    Kernels::Baseline
}

/// The instruction set the kernels run with on this CPU, for benchmark reports.
pub fn kernel_instruction_set() -> &'static str {
    kernels().name()
}

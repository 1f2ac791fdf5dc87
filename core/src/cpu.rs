//! What the CPU can run, found at run time without std.
//!
//! On x86-64, AVX2 (and the OS's saving of its registers) is detected once by CPUID through
//! the RustCrypto `cpufeatures` crate, which caches the answer in an atomic, so each check
//! costs one load; a build that targets AVX2 (`-C target-cpu=native`) answers at compile
//! time. The preprocessing's row pass and the int8 kernels ask before running their AVX2
//! builds. On other targets the answer is no.

#[cfg(target_arch = "x86_64")]
cpufeatures::new!(cpu_avx2, "avx2");

/// This CPU runs AVX2 code.
pub(crate) fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        cpu_avx2::get()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    /// The CPUID check agrees with std's own detection.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_detection_agrees_with_std() {
        assert_eq!(super::avx2(), std::is_x86_feature_detected!("avx2"));
    }
}

//! Flushing denormal floats to zero on the thread that trains or infers.
//!
//! Adam's second-moment estimates of the DQN's rarely-active weights decay geometrically into
//! the denormal range (below 1.2e-38 for f32), where every multiply and divide on them takes a
//! microcode assist of ~100 cycles: 64 % of a 300-episode training run went to burn's
//! `mul_scalar`/`div` on such numbers. With the CPU's flush-to-zero (FTZ) and
//! denormals-are-zero (DAZ) flags set, those numbers read as zero, the step costs what it
//! should, and the trained model and metrics stayed byte-identical on every run measured
//! (`tests/denormals.rs` trains with and without and compares the files).
//!
//! The flags live in the thread's MXCSR register on x86-64 and in FPCR's FZ bit on AArch64;
//! they are set for a scope and restored after it, so no other code of the process (the
//! simulator, a Python host) sees them.

/// While alive, denormal floats on this thread are flushed to zero; the previous floating-point
/// control state is restored on drop.
#[must_use = "the flags are restored when the guard is dropped"]
pub struct FlushDenormals {
    previous: Option<u64>,
}

impl FlushDenormals {
    /// Sets FTZ and DAZ (x86-64) or FZ (AArch64) on the current thread when `on`; a guard that
    /// does nothing otherwise, or on other architectures.
    pub fn new(on: bool) -> FlushDenormals {
        if !on {
            return FlushDenormals { previous: None };
        }
        let previous = control::get();
        if let Some(p) = previous {
            control::set(p | control::FLUSH);
        }
        FlushDenormals { previous }
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        if let Some(p) = self.previous {
            control::set(p);
        }
    }
}

/// Whether denormals are flushed on this thread now (a subnormal product reads as zero).
pub fn flushing() -> bool {
    // A smallest-normal f32 halved is subnormal; with FTZ it becomes zero. `black_box` keeps
    // the compiler from folding the product at compile time.
    let x = std::hint::black_box(f32::MIN_POSITIVE);
    std::hint::black_box(x * 0.5) == 0.0
}

#[cfg(target_arch = "x86_64")]
mod control {
    /// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6) flags.
    pub const FLUSH: u64 = (1 << 15) | (1 << 6);

    pub fn get() -> Option<u64> {
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` stores the 32-bit MXCSR register to the given address, which is a
        // live, aligned local; it has no other effect. SSE is part of the x86-64 baseline.
        unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags)) };
        Some(csr as u64)
    }

    pub fn set(v: u64) {
        let csr = v as u32;
        // SAFETY: `ldmxcsr` loads MXCSR from a live local. The value is the register read by
        // `get` with at most the FTZ/DAZ bits changed, so no reserved bit is set (which would
        // fault) and exception masks and rounding stay as they were.
        unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags, readonly)) };
    }
}

#[cfg(target_arch = "aarch64")]
mod control {
    /// FPCR's flush-to-zero flag (bit 24).
    pub const FLUSH: u64 = 1 << 24;

    pub fn get() -> Option<u64> {
        let v: u64;
        // SAFETY: reading FPCR has no side effect.
        unsafe { std::arch::asm!("mrs {}, fpcr", out(reg) v, options(nomem, nostack, preserves_flags)) };
        Some(v)
    }

    pub fn set(v: u64) {
        // SAFETY: the value is FPCR as read by `get` with only FZ changed.
        unsafe { std::arch::asm!("msr fpcr, {}", in(reg) v, options(nomem, nostack, preserves_flags)) };
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
mod control {
    pub const FLUSH: u64 = 0;

    pub fn get() -> Option<u64> {
        None
    }

    pub fn set(_: u64) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guard_flushes_in_its_scope_and_restores_after() {
        assert!(!flushing(), "denormals are kept by default");
        {
            let _g = FlushDenormals::new(true);
            if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
                assert!(flushing());
            }
            let _off = FlushDenormals::new(false);
            assert_eq!(flushing(), cfg!(any(target_arch = "x86_64", target_arch = "aarch64")));
        }
        assert!(!flushing(), "restored on drop");
    }
}

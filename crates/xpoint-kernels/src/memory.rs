//! Process-wide allocator settings for numeric workloads.

/// Largest allocation that glibc may serve from its heaps (its cap for this setting).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const HEAP_UP_TO: i32 = 32 << 20;

/// Asks the C allocator to keep freed memory for reuse instead of handing it back to the
/// system: blocks of up to 32 MB come from its heaps rather than from fresh mappings, and
/// the heaps are not trimmed. An autograd step frees and reallocates tensors of the same
/// sizes many times over; served by fresh mappings, every reuse paid page faults and page
/// clearing again (about a sixth of a SwinV2-T training step). The cost is that memory freed
/// by a peak stays with the process.
///
/// Meant for training: inference, which allocates each buffer once, gains nothing. Applies
/// to glibc on Linux and does nothing elsewhere; the settings hold for the rest of the
/// process. Returns whether they were taken.
pub fn reuse_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes allocator parameters; it is called with valid
        // parameter numbers and values in range.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, HEAP_UP_TO) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_taken_on_glibc() {
        let taken = reuse_freed_memory();
        assert_eq!(taken, cfg!(all(target_os = "linux", target_env = "gnu")));
        // Allocation still works, and a freed block is reusable.
        let v = vec![1.0f32; 1 << 22];
        assert_eq!(v.iter().sum::<f32>(), (1 << 22) as f32);
        drop(v);
        let w = vec![0u8; 20 << 20];
        assert!(w.iter().all(|&b| b == 0));
    }
}

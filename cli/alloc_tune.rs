//! Allocator tuning for the tensor code: candle allocates a fresh buffer for every op, and with
//! glibc's defaults buffers above the (dynamic) mmap threshold are mapped and unmapped each time,
//! so every op pays page faults and page clearing (perf: ~25 % of a dynamics update). Keeping
//! freed memory in the heap instead makes those allocations reuse warm pages.

/// Raise glibc's mmap and trim thresholds so large freed buffers stay in the heap (no-op
/// elsewhere). Call once, before any allocation-heavy work.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc <malloc.h>: M_TRIM_THRESHOLD = -1, M_MMAP_THRESHOLD = -3.
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: mallopt only changes allocator parameters; it is called before other threads
        // start and takes plain integers.
        unsafe {
            mallopt(-3, 512 << 20);
            mallopt(-1, 1 << 30);
        }
    }
}

//! The allocator settings of every command that runs tensors, and the same settings as glibc
//! tunables for a process that is not this one (`scripts/bench-vs-pytorch.sh` gives them to
//! the PyTorch reference, so that both sides of that comparison allocate alike).
//!
//! libtorch allocates and frees tensors of megabytes at every step. Above glibc's mmap
//! threshold (adaptive, from 128 KiB) each is a fresh mapping whose pages the kernel faults
//! in and zeroes, then unmaps: a third of `fa-ddqn bench`'s time went to page faults. With a
//! fixed 64 MiB threshold and up to 1 GiB of freed memory kept, they are reused from the
//! heap instead (the README's learning figures: a learning step of the CPU configuration
//! 1.35× faster, of `small` at 224² 2×).

/// Allocations at least this large get a mapping of their own (`M_MMAP_THRESHOLD`).
const MMAP_THRESHOLD: i32 = 64 << 20;

/// Freed memory kept at the top of the heap before it is handed back (`M_TRIM_THRESHOLD`).
const TRIM_THRESHOLD: i32 = 1 << 30;

/// Sets [`MMAP_THRESHOLD`] and [`TRIM_THRESHOLD`]. Call it before any other thread starts.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)] // libc's `mallopt` is a foreign function
pub fn keep_tensor_memory() {
    // SAFETY: mallopt only sets two allocator parameters, to valid values; no thread that
    // could allocate concurrently runs yet.
    let set = unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
            && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    };
    if !set {
        tracing::warn!("cannot set the allocator's mmap and trim thresholds (mallopt)");
    }
}

/// Elsewhere the platform's allocator keeps its own settings.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_tensor_memory() {}

/// [`keep_tensor_memory`]'s settings as a `GLIBC_TUNABLES` value, where it sets any.
pub fn as_glibc_tunables() -> Option<String> {
    cfg!(all(target_os = "linux", target_env = "gnu")).then(|| {
        format!(
            "glibc.malloc.mmap_threshold={MMAP_THRESHOLD}:glibc.malloc.trim_threshold={TRIM_THRESHOLD}"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn the_tunables_name_glibcs_parameters_with_the_values_set() {
        let tunables = as_glibc_tunables().expect("glibc has tunables");
        let pairs: Vec<(&str, i64)> = tunables
            .split(':')
            .map(|pair| {
                let (name, value) = pair.split_once('=').expect("name=value");
                (name, value.parse().expect("a number of bytes"))
            })
            .collect();
        assert_eq!(
            pairs,
            [
                ("glibc.malloc.mmap_threshold", 64 << 20),
                ("glibc.malloc.trim_threshold", 1 << 30)
            ]
        );
    }
}

// mimalloc: glibc mmaps each tensor buffer over 32 MB afresh, and those page faults cost a large share of training time.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    // candle's CPU backend runs large elementwise ops on its own spin-waiting thread pool
    // beside rayon's (matmul, the fused graph ops). On 2 cores the two pools fight: a
    // training step of the `small` preset took 3.5-6x longer with it (`hangar bench train
    // --preset small --meshes 4 --vertices 6000`: 3.7-6.2 s -> 1.05 s an epoch). One thread
    // for candle's pool unless the user says otherwise; rayon keeps every core. Set before
    // any thread exists, so nothing reads the environment concurrently.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    name_rayon_thread_count();
    keep_freed_memory();
    disable_transparent_huge_pages();
    // One command, then exit: the run's large structures are left to the exit to reclaim.
    hangar_util::drop::leave_to_exit();
    std::process::exit(hangar::cli::main())
}

/// Sets `RAYON_NUM_THREADS`, unless given, to the count rayon's pool takes anyway (the
/// available parallelism). candle asks for a thread count at every matmul and, without the
/// variable, counts physical cores by reading /proc/cpuinfo each time (dozens of times a
/// training step). Children inherit it, as they do
/// `CANDLE_NUM_THREADS`; it is the count their own rayon would take on this machine.
fn name_rayon_thread_count() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
}

/// Tells mimalloc to keep the pages it frees instead of returning them to the kernel a
/// second after they empty (`mi_option_purge_delay` -1), unless `MIMALLOC_PURGE_DELAY` says
/// otherwise. A training step frees and reallocates tensor buffers of changing sizes all
/// along, so each purge came back as `madvise` plus a page fault a page: with both
/// this and [`name_rayon_thread_count`], the default pipeline's training took 66-73 s
/// instead of 76-84 s (kernel time 19-21 -> 9-10 s), the same losses, 2 % more peak RSS. Freed memory is
/// still reused within the process; only its return to the kernel waits for the exit.
fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    // SAFETY: sets one integer option; mimalloc reads its options atomically.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
}

/// The purge delay's place in `mi_option_e` of mimalloc v3's mimalloc.h (libmimalloc-sys
/// names no constant for it; a test holds it to the option's documented default).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Turns transparent huge pages off for this process and its children, unless
/// `MIMALLOC_ALLOW_THP` says otherwise. mimalloc asks for them on its arenas, and each
/// first touch of one zeroes 2 MiB: on the 2-core reference machine that kernel work was
/// most of a no-op run at 5*10^4 jobs (sys 1.2-2.7 s of 2.2-3.7 s wall, 1.5 s without)
/// and half of a training epoch (`hangar bench train --meshes 8`: 4.4 -> 2.3 s). The flag
/// is checked at each page fault, so memory mapped before this call is covered too.
fn disable_transparent_huge_pages() {
    if std::env::var_os("MIMALLOC_ALLOW_THP").is_some() {
        return;
    }
    // SAFETY: PR_SET_THP_DISABLE takes plain integers and touches no memory of ours.
    #[cfg(target_os = "linux")]
    unsafe {
        libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_purge_delay_option_is_the_one_named() {
        // options.c gives the purge delay 1000 (ms); the options beside it default to 1 and
        // 0, so a renumbered enum fails here.
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert_eq!(unsafe { libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY) }, 1000);
        }
    }
}

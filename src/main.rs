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
    disable_transparent_huge_pages();
    // One command, then exit: the run's large structures are left to the exit to reclaim.
    hangar_util::drop::leave_to_exit();
    std::process::exit(hangar::cli::main())
}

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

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
    std::process::exit(hangar::cli::main())
}

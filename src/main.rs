// mimalloc: glibc mmaps each tensor buffer over 32 MB afresh, and those page faults cost a large share of training time.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    std::process::exit(hangar::cli::main())
}

fn main() {
    std::process::exit(hangar::cli::main())
}

fn main() {
    std::process::exit(railcal::cli::main());
}

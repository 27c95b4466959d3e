fn main() -> std::process::ExitCode {
    railcal::cli::main()
}

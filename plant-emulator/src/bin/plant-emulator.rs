//! `plant-emulator`: a thin wrapper over [`plant_emulator::cli`].

fn main() {
    std::process::exit(plant_emulator::cli::main_with_args(std::env::args_os()));
}

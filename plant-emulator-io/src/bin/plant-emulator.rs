//! `plant-emulator`: a thin wrapper over [`plant_emulator_io::cli`].

fn main() {
    std::process::exit(plant_emulator_io::cli::main_with_args(std::env::args_os()));
}

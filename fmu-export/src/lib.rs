//! The harness's controller and its built-in plant as FMI 2.0 and 3.0 co-simulation FMUs.
//!
//! This crate is the library inside every exported FMU (a cdylib that exports the FMI C API,
//! `ffi`) and the writer of their archives ([`write_fmu`], which `hil fmu export` calls). An
//! archive holds this library, its model description and, in `resources/`, the model and its
//! whole configuration ([`Exported`]); an instance reads them back when it is instantiated.
//!
//! - [`controller_model`]: the controller node on the FMU's inputs, one cycle a step;
//! - [`plant_model`]: the two servos, any step;
//! - [`model`]: what both are, and the FMI rules around them ([`model::Session`]);
//! - [`description`]: the `modelDescription.xml`.

pub mod controller_model;
pub mod description;
mod ffi;
pub mod model;
pub mod plant_model;

pub use description::Fmi;
pub use model::{Exported, Model, ModelError, Session, RESOURCE_FILE};

use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The file name of this crate's shared library, as cargo builds it.
pub const LIBRARY: &str = "libfmu_export.so";

/// Why an FMU could not be written.
#[derive(Debug, Error)]
pub enum ExportError {
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error(
        "the FMU library {LIBRARY} is not beside {} nor in its deps/ (it is built with `hil`: \
         cargo build --release -p hil)",
        exe.display()
    )]
    NoLibrary { exe: PathBuf },
    #[error("cannot read the FMU library {}: {reason}", path.display())]
    Library { path: PathBuf, reason: String },
    #[error("cannot write {}: {reason}", path.display())]
    Write { path: PathBuf, reason: String },
}

/// This crate's shared library beside the running executable: `target/release/hil` finds
/// `target/release/deps/libfmu_export.so`, built with it as its dependency. Only then one
/// beside it: cargo refreshes that copy only when this crate is built on its own, so it can be
/// older than the executable.
pub fn find_library() -> Result<PathBuf, ExportError> {
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().unwrap_or(Path::new("."));
    [dir.join("deps").join(LIBRARY), dir.join(LIBRARY)]
        .into_iter()
        .find(|p| p.is_file())
        .ok_or(ExportError::NoLibrary { exe })
}

/// What the archive is called inside and how it describes itself.
#[derive(Debug, Clone)]
pub struct Names {
    /// The library's name in `binaries/` (and the FMU's model identifier).
    pub model_identifier: String,
    pub model_name: String,
    pub description: String,
}

/// Write the FMU of `exported` to `out`: FMI `fmi`, the library at `library` as its binary.
pub fn write_fmu(
    out: &Path,
    exported: &Exported,
    fmi: Fmi,
    names: &Names,
    library: &Path,
) -> Result<(), ExportError> {
    let model = exported.model()?;
    let variables = model.variables();
    let calculated = model.calculated();
    let token = exported.token();
    let xml = description::write(
        fmi,
        &description::Header {
            model_name: &names.model_name,
            model_identifier: &names.model_identifier,
            description: &names.description,
            token: &token,
            variable_step: model.variable_step(),
            experiment: model.experiment(),
            calculated: &calculated,
        },
        &variables,
    );
    let binary = std::fs::read(library).map_err(|e| ExportError::Library {
        path: library.to_owned(),
        reason: e.to_string(),
    })?;
    let platform = fmu::platform(fmi == Fmi::V3);
    let failed = |e: &dyn std::fmt::Display| ExportError::Write {
        path: out.to_owned(),
        reason: e.to_string(),
    };
    // Written beside `out` and renamed: a failed write leaves no half archive.
    let partial = out.with_extension("fmu.partial");
    let file = std::fs::File::create(&partial).map_err(|e| failed(&e))?;
    let written = zip_into(file, &xml, &binary, &exported.to_json(), platform, names);
    match written.and_then(|()| std::fs::rename(&partial, out).map_err(|e| e.to_string())) {
        Ok(()) => Ok(()),
        Err(reason) => {
            let _ = std::fs::remove_file(&partial);
            Err(ExportError::Write {
                path: out.to_owned(),
                reason,
            })
        }
    }
}

/// The archive's three entries into `file`.
fn zip_into(
    file: std::fs::File,
    xml: &str,
    binary: &[u8],
    json: &str,
    platform: &str,
    names: &Names,
) -> Result<(), String> {
    let failed = |e: &dyn std::fmt::Display| e.to_string();
    let mut zip = zip::ZipWriter::new(file);
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    let entries: [(String, &[u8]); 3] = [
        ("modelDescription.xml".into(), xml.as_bytes()),
        (
            format!("binaries/{platform}/{}.so", names.model_identifier),
            binary,
        ),
        (format!("resources/{RESOURCE_FILE}"), json.as_bytes()),
    ];
    for (name, bytes) in entries {
        zip.start_file(name, options).map_err(|e| failed(&e))?;
        zip.write_all(bytes).map_err(|e| failed(&e))?;
    }
    zip.finish().map_err(|e| failed(&e))?;
    Ok(())
}

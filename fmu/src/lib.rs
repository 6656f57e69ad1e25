//! FMI 2.0 co-simulation FMUs, imported: the archive unpacked, its model description read
//! ([`description`]), its shared library loaded and driven through the FMI 2.0 C API (the
//! `unsafe` code, with its invariants, is all in `library`), and an FMU as the emulator's
//! plant ([`plant`]).
//!
//! Loading an FMU runs its code in this process: only load FMUs you trust.

pub mod description;
mod library;
pub mod plant;

pub use description::{Causality, Kind, ModelDescription, Variable};
use std::ffi::c_uint;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The platform directory of `binaries/` this build loads from.
pub const PLATFORM: &str = if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
    "linux64"
} else if cfg!(all(target_os = "linux", target_arch = "aarch64")) {
    "aarch64-linux"
} else {
    "unsupported"
};

/// An FMU that cannot be used, or a call it failed: one line, naming what and the value.
#[derive(Debug, thiserror::Error)]
pub enum FmuError {
    #[error("{}: not an FMU: {reason}", path.display())]
    NotAnFmu { path: PathBuf, reason: String },
    #[error("modelDescription.xml: {reason}")]
    Description { reason: String },
    #[error("FMI version {found:?}: only FMI 2.0 co-simulation FMUs can be imported yet")]
    Version { found: String },
    #[error("the FMU has no co-simulation interface (model exchange only)")]
    NoCoSimulation,
    #[error("no binary for this platform ({PLATFORM}): binaries/ holds {found:?}")]
    NoBinary { found: Vec<String> },
    #[error("cannot load {}: {reason}", library.display())]
    Load { library: PathBuf, reason: String },
    #[error("cannot preload {}: {reason}", library.display())]
    Preload { library: PathBuf, reason: String },
    #[error("variable '{name}': {problem}")]
    Variable { name: String, problem: String },
    #[error("{function} failed (status {status}){}", messages_suffix(messages))]
    Call {
        function: &'static str,
        status: i32,
        messages: Vec<String>,
    },
    #[error("fmu map: {0}")]
    Map(String),
}

fn messages_suffix(messages: &[String]) -> String {
    if messages.is_empty() {
        String::new()
    } else {
        format!("; the FMU said: {}", messages.join(" | "))
    }
}

/// An FMU unpacked in a directory of its own (removed when the last user is dropped).
#[derive(Debug)]
pub struct Fmu {
    path: PathBuf,
    dir: tempfile::TempDir,
    description: ModelDescription,
    library: PathBuf,
}

impl Fmu {
    /// Unpack and check the FMU at `path`: a zip with an FMI 2.0 description, a co-simulation
    /// interface and a binary for this platform.
    pub fn open(path: &Path) -> Result<Self, FmuError> {
        let not = |reason: String| FmuError::NotAnFmu {
            path: path.to_owned(),
            reason,
        };
        let file = std::fs::File::open(path).map_err(|e| not(e.to_string()))?;
        let mut zip = zip::ZipArchive::new(file).map_err(|e| not(format!("{e}")))?;
        let mut xml = String::new();
        zip.by_name("modelDescription.xml")
            .map_err(|_| not("no modelDescription.xml in the archive".into()))?
            .read_to_string(&mut xml)
            .map_err(|e| not(format!("modelDescription.xml: {e}")))?;
        let description = description::parse(&xml)?;
        let cs = description
            .co_simulation
            .as_ref()
            .ok_or(FmuError::NoCoSimulation)?;
        let dir = tempfile::Builder::new()
            .prefix("fmu-")
            .tempdir()
            .map_err(|e| not(format!("cannot unpack: {e}")))?;
        zip.extract(dir.path())
            .map_err(|e| not(format!("cannot unpack: {e}")))?;
        let library = dir
            .path()
            .join("binaries")
            .join(PLATFORM)
            .join(format!("{}.so", cs.model_identifier));
        if !library.is_file() {
            let found = std::fs::read_dir(dir.path().join("binaries"))
                .map(|d| {
                    d.filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect()
                })
                .unwrap_or_default();
            return Err(FmuError::NoBinary { found });
        }
        Ok(Self {
            path: path.to_owned(),
            dir,
            description,
            library,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn description(&self) -> &ModelDescription {
        &self.description
    }

    /// A real variable of causality `want`, by name.
    pub fn real(&self, name: &str, want: &[Causality]) -> Result<&Variable, FmuError> {
        let v = self
            .description
            .variable(name)
            .ok_or_else(|| FmuError::Variable {
                name: name.to_owned(),
                problem: format!(
                    "not in the FMU (it has {})",
                    self.description
                        .variables
                        .iter()
                        .map(|v| v.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        if v.kind != Kind::Real {
            return Err(FmuError::Variable {
                name: name.to_owned(),
                problem: format!("is {:?}, not Real", v.kind),
            });
        }
        if !want.contains(&v.causality) {
            return Err(FmuError::Variable {
                name: name.to_owned(),
                problem: format!("has causality {:?}, expected {want:?}", v.causality),
            });
        }
        Ok(v)
    }

    /// A co-simulation instance, not yet initialised.
    pub fn instantiate(&self, name: &str) -> Result<Instance, FmuError> {
        // One instantiation at a time in the process: an FMU may start something on its first
        // (a pythonfmu FMU its Python interpreter) that two threads must not start at once.
        let _one = INSTANTIATING.lock().unwrap_or_else(|e| e.into_inner());
        let api = library::load(&self.library)?;
        let env = library::Env::new();
        let resources = format!("file://{}", self.dir.path().join("resources").display());
        let component = api.instantiate(
            &library::c_string(name),
            &library::c_string(&self.description.guid),
            &library::c_string(&resources),
            &env,
        );
        if component.is_null() {
            return Err(FmuError::Call {
                function: "fmi2Instantiate",
                status: -1,
                messages: take(&env.messages),
            });
        }
        Ok(Instance {
            api,
            component,
            env,
            initialised: false,
        })
    }
}

static INSTANTIATING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Open `path` with its symbols global, kept loaded: a library the FMU's binary needs but
/// does not name (a pythonfmu FMU's libpython).
pub fn preload(path: &Path) -> Result<(), FmuError> {
    library::preload(path)
}

fn take(messages: &library::Messages) -> Vec<String> {
    messages
        .lock()
        .map(|mut m| std::mem::take(&mut *m))
        .unwrap_or_default()
}

/// A co-simulation instance of an FMU, on the thread that made it.
pub struct Instance {
    api: &'static library::Api,
    component: library::Component,
    env: Box<library::Env>,
    initialised: bool,
}

impl std::fmt::Debug for Instance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Instance")
            .field("initialised", &self.initialised)
            .finish()
    }
}

impl Instance {
    fn check(&self, function: &'static str, status: i32) -> Result<(), FmuError> {
        if status == library::OK || status == library::WARNING {
            return Ok(());
        }
        Err(FmuError::Call {
            function,
            status,
            messages: take(&self.env.messages),
        })
    }

    /// Reals by value reference, before or after initialisation.
    pub fn set_real(&mut self, vr: &[u32], values: &[f64]) -> Result<(), FmuError> {
        let vr: Vec<c_uint> = vr.to_vec();
        let s = self.api.set_real(self.component, &vr, values);
        self.check("fmi2SetReal", s)
    }

    pub fn get_real(&mut self, vr: &[u32], values: &mut [f64]) -> Result<(), FmuError> {
        let vr: Vec<c_uint> = vr.to_vec();
        let s = self.api.get_real(self.component, &vr, values);
        self.check("fmi2GetReal", s)
    }

    /// Set up at `start` s, initialise: the parameters set before apply.
    pub fn initialise(&mut self, start: f64) -> Result<(), FmuError> {
        // Under the instantiation lock, for the same reason.
        let _one = INSTANTIATING.lock().unwrap_or_else(|e| e.into_inner());
        let s = self.api.setup_experiment(self.component, start);
        self.check("fmi2SetupExperiment", s)?;
        let s = self.api.enter_initialization_mode(self.component);
        self.check("fmi2EnterInitializationMode", s)?;
        let s = self.api.exit_initialization_mode(self.component);
        self.check("fmi2ExitInitializationMode", s)?;
        self.initialised = true;
        Ok(())
    }

    /// One communication step of `h` s from `at` s.
    pub fn do_step(&mut self, at: f64, h: f64) -> Result<(), FmuError> {
        let s = self.api.do_step(self.component, at, h);
        self.check("fmi2DoStep", s)
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        if self.initialised {
            let _ = self.api.terminate(self.component);
        }
        // The component goes before its environment (`env` is dropped after this body).
        self.api.free_instance(self.component);
    }
}

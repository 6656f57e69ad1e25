//! FMI 2.0 and 3.0 co-simulation FMUs, imported: the archive unpacked, its model description read
//! ([`description`]), its shared library loaded and driven through the FMI 2.0 C API (the
//! `unsafe` code, with its invariants, is all in `library`; FMI 3.0 through its own calls), and an FMU as the emulator's
//! plant ([`plant`]).
//!
//! Loading an FMU runs its code in this process: only load FMUs you trust.

pub mod description;
mod library;
pub mod plant;

pub use description::{Causality, Kind, ModelDescription, Variable};
use std::collections::BTreeMap;
use std::ffi::c_uint;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

#[cfg(not(all(
    target_os = "linux",
    any(target_arch = "x86_64", target_arch = "aarch64")
)))]
compile_error!("FMU import is written for x86-64 and AArch64 Linux (its logger's calling convention, its binaries' directories)");

/// The platform directory of `binaries/` this build loads from, as FMI 2.0 and 3.0 name it.
pub fn platform(fmi3: bool) -> &'static str {
    match (
        cfg!(target_arch = "x86_64"),
        cfg!(target_arch = "aarch64"),
        fmi3,
    ) {
        (true, _, false) => "linux64",
        (true, _, true) => "x86_64-linux",
        (_, true, _) => "aarch64-linux",
        _ => "unsupported",
    }
}

/// An FMU that cannot be used, or a call it failed: one line, naming what and the value.
#[derive(Debug, thiserror::Error)]
pub enum FmuError {
    #[error("{}: not an FMU: {reason}", path.display())]
    NotAnFmu { path: PathBuf, reason: String },
    #[error("modelDescription.xml: {reason}")]
    Description { reason: String },
    #[error("FMI version {found:?}: FMI 2.0 and 3.0 co-simulation FMUs can be imported")]
    Version { found: String },
    #[error("the FMU has no co-simulation interface (model exchange only)")]
    NoCoSimulation,
    #[error(
        "no binary for this platform: no binaries/{platform}/{library} (binaries/ holds {found:?})"
    )]
    NoBinary {
        platform: &'static str,
        library: String,
        found: Vec<String>,
    },
    #[error("cannot load {}: {reason}", library.display())]
    Load { library: PathBuf, reason: String },
    #[error("cannot preload {}: {reason}", library.display())]
    Preload { library: PathBuf, reason: String },
    #[error("{}: variable '{name}': {problem}", fmu.display())]
    Variable {
        fmu: PathBuf,
        name: String,
        problem: String,
    },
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
    /// Its instances alive now.
    live: Arc<AtomicUsize>,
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
        let platform = platform(description.fmi3);
        let library = dir
            .path()
            .join("binaries")
            .join(platform)
            .join(format!("{}.so", cs.model_identifier));
        if !library.is_file() {
            let found = std::fs::read_dir(dir.path().join("binaries"))
                .map(|d| {
                    d.filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect()
                })
                .unwrap_or_default();
            return Err(FmuError::NoBinary {
                platform,
                library: format!("{}.so", cs.model_identifier),
                found,
            });
        }
        Ok(Self {
            path: path.to_owned(),
            dir,
            description,
            library,
            live: Arc::default(),
        })
    }

    /// [`Self::open`], once per process for each FMU file (by its canonical path, size and
    /// modification time): every run of a campaign shares the unpacked FMU, and its library is
    /// loaded once, not once a run.
    pub fn open_shared(path: &Path) -> Result<Arc<Self>, FmuError> {
        static OPENED: Mutex<BTreeMap<FileKey, Arc<Fmu>>> = Mutex::new(BTreeMap::new());
        let not = |reason: String| FmuError::NotAnFmu {
            path: path.to_owned(),
            reason,
        };
        let canonical = std::fs::canonicalize(path).map_err(|e| not(e.to_string()))?;
        let meta = std::fs::metadata(&canonical).map_err(|e| not(e.to_string()))?;
        let key = (canonical, meta.len(), meta.modified().ok());
        let mut opened = OPENED.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(fmu) = opened.get(&key) {
            return Ok(fmu.clone());
        }
        let fmu = Arc::new(Self::open(path)?);
        opened.insert(key, fmu.clone());
        Ok(fmu)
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
                fmu: self.path.clone(),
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
                fmu: self.path.clone(),
                name: name.to_owned(),
                problem: format!("is {:?}, not Real (FMI 3.0: Float64)", v.kind),
            });
        }
        if !want.contains(&v.causality) {
            return Err(FmuError::Variable {
                fmu: self.path.clone(),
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
        let cs = self
            .description
            .co_simulation
            .as_ref()
            .expect("checked on open");
        if cs.can_be_instantiated_only_once_per_process && self.live.load(Ordering::SeqCst) > 0 {
            return Err(FmuError::Call {
                function: "fmi2Instantiate",
                status: -1,
                messages: vec![format!(
                    "{} can be instantiated only once per process, and an instance lives: run it with one job",
                    self.path.display()
                )],
            });
        }
        let env = library::Env::new();
        let resources = self.dir.path().join("resources");
        let (name, token) = (
            library::c_string(name),
            library::c_string(&self.description.guid),
        );
        let (api, component, function) = if self.description.fmi3 {
            // FMI 3.0 takes a path with its separator at the end, FMI 2.0 a URI.
            let path = library::c_string(&format!("{}/", resources.display()));
            let api = library::load3(&self.library)?;
            let c = api.instantiate(&name, &token, &path, &env);
            (Api::V3(api), c, "fmi3InstantiateCoSimulation")
        } else {
            let uri = library::c_string(&file_uri(&resources));
            let api = library::load(&self.library)?;
            let c = api.instantiate(&name, &token, &uri, &env);
            (Api::V2(api), c, "fmi2Instantiate")
        };
        if component.is_null() {
            return Err(FmuError::Call {
                function,
                status: -1,
                messages: take(&env.messages),
            });
        }
        self.live.fetch_add(1, Ordering::SeqCst);
        Ok(Instance {
            api,
            component,
            env,
            initialised: false,
            worst: library::OK,
            live: self.live.clone(),
        })
    }
}

static INSTANTIATING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// An FMU file as [`Fmu::open_shared`] knows it: canonical path, size, modification time.
type FileKey = (PathBuf, u64, Option<std::time::SystemTime>);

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

/// A `file://` URI of an absolute path, its bytes outside the unreserved set escaped.
fn file_uri(path: &Path) -> String {
    let mut uri = String::from("file://");
    for b in path.to_string_lossy().bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            uri.push(b as char);
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    uri
}

/// The API an instance was made by.
#[derive(Clone, Copy)]
enum Api {
    V2(&'static library::Api),
    V3(&'static library::Api3),
}

/// A co-simulation instance of an FMU, on the thread that made it.
pub struct Instance {
    api: Api,
    component: library::Component,
    env: Box<library::Env>,
    initialised: bool,
    /// The worst status a call returned: after an error no fmi2Terminate, after a fatal
    /// error no call at all (FMI 2.0's and 3.0's state machines).
    worst: i32,
    live: Arc<AtomicUsize>,
}

impl std::fmt::Debug for Instance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Instance")
            .field("initialised", &self.initialised)
            .finish()
    }
}

impl Instance {
    fn check(&mut self, function: &'static str, status: i32) -> Result<(), FmuError> {
        if status == library::OK || status == library::WARNING {
            return Ok(());
        }
        self.worst = self.worst.max(status);
        Err(FmuError::Call {
            function,
            status,
            messages: take(&self.env.messages),
        })
    }

    /// Reals by value reference, before or after initialisation.
    pub fn set_real(&mut self, vr: &[u32], values: &[f64]) -> Result<(), FmuError> {
        let vr: Vec<c_uint> = vr.to_vec();
        match self.api {
            Api::V2(a) => self.check("fmi2SetReal", a.set_real(self.component, &vr, values)),
            Api::V3(a) => self.check("fmi3SetFloat64", a.set_float64(self.component, &vr, values)),
        }
    }

    pub fn get_real(&mut self, vr: &[u32], values: &mut [f64]) -> Result<(), FmuError> {
        let vr: Vec<c_uint> = vr.to_vec();
        match self.api {
            Api::V2(a) => self.check("fmi2GetReal", a.get_real(self.component, &vr, values)),
            Api::V3(a) => self.check("fmi3GetFloat64", a.get_float64(self.component, &vr, values)),
        }
    }

    /// Set up at `start` s, initialise: the parameters set before apply.
    pub fn initialise(&mut self, start: f64) -> Result<(), FmuError> {
        // Under the instantiation lock, for the same reason.
        let _one = INSTANTIATING.lock().unwrap_or_else(|e| e.into_inner());
        let c = self.component;
        match self.api {
            Api::V2(a) => {
                self.check("fmi2SetupExperiment", a.setup_experiment(c, start))?;
                self.check(
                    "fmi2EnterInitializationMode",
                    a.enter_initialization_mode(c),
                )?;
                self.check("fmi2ExitInitializationMode", a.exit_initialization_mode(c))?;
            }
            Api::V3(a) => {
                self.check(
                    "fmi3EnterInitializationMode",
                    a.enter_initialization_mode(c, start),
                )?;
                self.check("fmi3ExitInitializationMode", a.exit_initialization_mode(c))?;
            }
        }
        self.initialised = true;
        Ok(())
    }

    /// One communication step of `h` s from `at` s.
    pub fn do_step(&mut self, at: f64, h: f64) -> Result<(), FmuError> {
        match self.api {
            Api::V2(a) => self.check("fmi2DoStep", a.do_step(self.component, at, h)),
            Api::V3(a) => {
                let (s, terminate) = a.do_step(self.component, at, h);
                self.check("fmi3DoStep", s)?;
                if terminate {
                    return Err(FmuError::Call {
                        function: "fmi3DoStep (the FMU ended the simulation)",
                        status: s,
                        messages: take(&self.env.messages),
                    });
                }
                Ok(())
            }
        }
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        self.live.fetch_sub(1, Ordering::SeqCst);
        if self.worst >= library::FATAL {
            // Nothing may be called after a fatal error: the component is left as it is.
            return;
        }
        self.initialised &= self.worst < library::ERROR;
        // The component goes before its environment (`env` is dropped after this body).
        match self.api {
            Api::V2(a) => {
                if self.initialised {
                    let _ = a.terminate(self.component);
                }
                a.free_instance(self.component);
            }
            Api::V3(a) => {
                if self.initialised {
                    let _ = a.terminate(self.component);
                }
                a.free_instance(self.component);
            }
        }
    }
}

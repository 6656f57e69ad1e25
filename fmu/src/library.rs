//! The FMI 2.0 C API of a loaded FMU library: every `unsafe` of the crate is here.
//!
//! Invariants the safe wrapper ([`crate::Instance`]) keeps:
//! - a library, once loaded, is never unloaded (it is leaked): an FMU may keep threads or an
//!   embedded interpreter that cannot survive it, and every instance's function pointers
//!   stay valid for the process's life;
//! - a component is used only through the `Api` of the library that made it, from the thread
//!   that made it (the instance is neither `Send` nor `Sync`), and freed exactly once;
//! - the logger is declared without its variadic tail: on the x86-64 and AArch64 Linux ABIs
//!   a function that reads only its fixed arguments may be called as a variadic one. It
//!   reads C strings only when they are not null (some FMUs pass a null category);
//! - the component environment the logger receives is the instance's boxed message buffer,
//!   which outlives the component (it is dropped after `fmi2FreeInstance`).

use crate::FmuError;
use std::collections::BTreeMap;
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

pub(crate) type Component = *mut c_void;
type Status = c_int;
pub(crate) const OK: Status = 0;
pub(crate) const WARNING: Status = 1;
pub(crate) const ERROR: Status = 3;
pub(crate) const FATAL: Status = 4;
const CO_SIMULATION: c_int = 1;

/// The messages an FMU logged, kept for the error that follows them.
pub(crate) type Messages = Mutex<Vec<String>>;
/// At most this many messages are kept (the last ones).
const MAX_MESSAGES: usize = 20;

#[repr(C)]
struct CallbackFunctions {
    logger: unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char),
    allocate_memory: unsafe extern "C" fn(usize, usize) -> *mut c_void,
    free_memory: unsafe extern "C" fn(*mut c_void),
    step_finished: Option<unsafe extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

unsafe extern "C" fn logger(
    env: *mut c_void,
    _instance: *const c_char,
    status: Status,
    category: *const c_char,
    message: *const c_char,
) {
    let text = |p: *const c_char| {
        if p.is_null() {
            String::new()
        } else {
            // SAFETY: a non-null string the FMU passes is NUL-terminated (FMI 2.0, 2.1.5).
            unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
        }
    };
    // One line per message, whatever the FMU wrote (a Python traceback spans several).
    let message = text(message)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    let line = match text(category) {
        c if c.is_empty() => message,
        c => format!("[{c}] {message}"),
    };
    // SAFETY: `env` is the instance's `Messages`, alive while its component is (invariants).
    let messages = unsafe { &*(env as *const Messages) };
    if let Ok(mut m) = messages.lock() {
        if m.len() == MAX_MESSAGES {
            m.remove(0);
        }
        m.push(if status > WARNING {
            format!("{line} (status {status})")
        } else {
            line
        });
    }
}

unsafe extern "C" fn allocate_memory(n: usize, size: usize) -> *mut c_void {
    // SAFETY: calloc's contract; the FMU frees with `free_memory`.
    unsafe { libc::calloc(n, size) }
}

unsafe extern "C" fn free_memory(p: *mut c_void) {
    // SAFETY: `p` came from `allocate_memory` (or is null).
    unsafe { libc::free(p) }
}

type Instantiate = unsafe extern "C" fn(
    *const c_char,
    c_int,
    *const c_char,
    *const c_char,
    *const CallbackFunctions,
    c_int,
    c_int,
) -> Component;
type SetupExperiment = unsafe extern "C" fn(Component, c_int, f64, f64, c_int, f64) -> Status;
type OneArg = unsafe extern "C" fn(Component) -> Status;
type FreeInstance = unsafe extern "C" fn(Component);
type SetReal = unsafe extern "C" fn(Component, *const c_uint, usize, *const f64) -> Status;
type GetReal = unsafe extern "C" fn(Component, *const c_uint, usize, *mut f64) -> Status;
type DoStep = unsafe extern "C" fn(Component, f64, f64, c_int) -> Status;

/// The FMI 2.0 functions of one loaded library.
pub(crate) struct Api {
    instantiate: Instantiate,
    setup_experiment: SetupExperiment,
    enter_initialization_mode: OneArg,
    exit_initialization_mode: OneArg,
    terminate: OneArg,
    free_instance: FreeInstance,
    set_real: SetReal,
    get_real: GetReal,
    do_step: DoStep,
}

/// Open `path` with its symbols global, for the libraries an FMU's binary needs but does not
/// name (a Python FMU's libpython); kept loaded.
pub(crate) fn preload(path: &Path) -> Result<(), FmuError> {
    // SAFETY: loading runs the library's initialisers; the caller names a library it trusts.
    let lib = unsafe {
        libloading::os::unix::Library::open(
            Some(path),
            libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL,
        )
    }
    .map_err(|e| FmuError::Preload {
        library: path.to_owned(),
        reason: e.to_string(),
    })?;
    std::mem::forget(lib);
    Ok(())
}

/// The function `name` of `lib`, of the C type `T` the caller names.
///
/// # Safety
/// `T` must be the function's type as its standard (FMI 2.0 or 3.0) declares it.
unsafe fn symbol<T: Copy>(
    lib: &libloading::Library,
    path: &Path,
    name: &str,
) -> Result<T, FmuError> {
    let mut bytes = name.as_bytes().to_vec();
    bytes.push(0);
    // SAFETY: the caller's.
    unsafe { lib.get::<T>(&bytes) }
        .map(|s| *s)
        .map_err(|e| FmuError::Load {
            library: path.to_owned(),
            reason: format!("no {name}: {e}"),
        })
}

/// The library at `path` loaded, once per process and path, and never unloaded (the
/// invariants): `A`, its functions as `build` takes them, from then on.
fn load_once<A: Sync + 'static>(
    loaded: &'static OnceLock<Mutex<BTreeMap<PathBuf, &'static A>>>,
    path: &Path,
    build: impl FnOnce(&libloading::Library) -> Result<A, FmuError>,
) -> Result<&'static A, FmuError> {
    let mut loaded = loaded
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(api) = loaded.get(path) {
        return Ok(api);
    }
    // SAFETY: loading runs the FMU's initialisers: the user chose to run this FMU.
    let lib = unsafe { libloading::Library::new(path) }.map_err(|e| FmuError::Load {
        library: path.to_owned(),
        reason: e.to_string(),
    })?;
    let api = build(&lib)?;
    // Never unloaded: the function pointers in `api` stay valid.
    std::mem::forget(lib);
    let api: &'static A = Box::leak(Box::new(api));
    loaded.insert(path.to_owned(), api);
    Ok(api)
}

/// The FMI 2.0 API of the library at `path`.
pub(crate) fn load(path: &Path) -> Result<&'static Api, FmuError> {
    static LOADED: OnceLock<Mutex<BTreeMap<PathBuf, &'static Api>>> = OnceLock::new();
    load_once(&LOADED, path, |lib| {
        // SAFETY: each name with its FMI 2.0 type, as declared above.
        unsafe {
            Ok(Api {
                instantiate: symbol(lib, path, "fmi2Instantiate")?,
                setup_experiment: symbol(lib, path, "fmi2SetupExperiment")?,
                enter_initialization_mode: symbol(lib, path, "fmi2EnterInitializationMode")?,
                exit_initialization_mode: symbol(lib, path, "fmi2ExitInitializationMode")?,
                terminate: symbol(lib, path, "fmi2Terminate")?,
                free_instance: symbol(lib, path, "fmi2FreeInstance")?,
                set_real: symbol(lib, path, "fmi2SetReal")?,
                get_real: symbol(lib, path, "fmi2GetReal")?,
                do_step: symbol(lib, path, "fmi2DoStep")?,
            })
        }
    })
}

/// What an instance's callbacks point at: its messages, and the callbacks themselves (the
/// FMU may keep the pointer to them past `fmi2Instantiate`). Boxed, so both stay put.
pub(crate) struct Env {
    pub(crate) messages: Messages,
    callbacks: CallbackFunctions,
}

impl Env {
    pub(crate) fn new() -> Box<Self> {
        let mut env = Box::new(Self {
            messages: Mutex::new(vec![]),
            callbacks: CallbackFunctions {
                logger,
                allocate_memory,
                free_memory,
                step_finished: None,
                component_environment: std::ptr::null_mut(),
            },
        });
        env.callbacks.component_environment = &env.messages as *const Messages as *mut c_void;
        env
    }
}

impl Api {
    /// A co-simulation component; null when the FMU refused. `env` must outlive it.
    pub(crate) fn instantiate(
        &self,
        name: &CStr,
        guid: &CStr,
        resources: &CStr,
        env: &Env,
    ) -> Component {
        // SAFETY: valid C strings; the callbacks and their environment live in `env`, which
        // the caller keeps until after `fmi2FreeInstance`.
        unsafe {
            (self.instantiate)(
                name.as_ptr(),
                CO_SIMULATION,
                guid.as_ptr(),
                resources.as_ptr(),
                &env.callbacks,
                0,
                1,
            )
        }
    }

    // SAFETY (each below): `c` is a live component of this library, used on its thread; the
    // slices' lengths are the counts passed.
    pub(crate) fn setup_experiment(&self, c: Component, start: f64) -> Status {
        unsafe { (self.setup_experiment)(c, 0, 0.0, start, 0, 0.0) }
    }
    pub(crate) fn enter_initialization_mode(&self, c: Component) -> Status {
        unsafe { (self.enter_initialization_mode)(c) }
    }
    pub(crate) fn exit_initialization_mode(&self, c: Component) -> Status {
        unsafe { (self.exit_initialization_mode)(c) }
    }
    pub(crate) fn terminate(&self, c: Component) -> Status {
        unsafe { (self.terminate)(c) }
    }
    pub(crate) fn free_instance(&self, c: Component) {
        unsafe { (self.free_instance)(c) }
    }
    pub(crate) fn set_real(&self, c: Component, vr: &[c_uint], values: &[f64]) -> Status {
        assert_eq!(vr.len(), values.len());
        unsafe { (self.set_real)(c, vr.as_ptr(), vr.len(), values.as_ptr()) }
    }
    pub(crate) fn get_real(&self, c: Component, vr: &[c_uint], values: &mut [f64]) -> Status {
        assert_eq!(vr.len(), values.len());
        unsafe { (self.get_real)(c, vr.as_ptr(), vr.len(), values.as_mut_ptr()) }
    }
    pub(crate) fn do_step(&self, c: Component, at: f64, h: f64) -> Status {
        unsafe { (self.do_step)(c, at, h, 1) }
    }
}

/// A C string of `s` (no interior NUL in what the crate passes).
pub(crate) fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', "")).expect("no NUL left")
}

// FMI 3.0. Its log callback has no variadic tail, and its instance environment is ours.

unsafe extern "C" fn log_message3(
    env: *mut c_void,
    status: Status,
    category: *const c_char,
    message: *const c_char,
) {
    // SAFETY: as `logger`'s: the same environment, the same strings.
    unsafe { logger(env, std::ptr::null(), status, category, message) }
}

type Instantiate3 = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    bool,
    bool,
    *const c_uint,
    usize,
    *mut c_void,
    Option<unsafe extern "C" fn(*mut c_void, Status, *const c_char, *const c_char)>,
    *const c_void,
) -> Component;
type EnterInitialization3 = unsafe extern "C" fn(Component, bool, f64, f64, bool, f64) -> Status;
type SetFloat64 =
    unsafe extern "C" fn(Component, *const c_uint, usize, *const f64, usize) -> Status;
type GetFloat64 = unsafe extern "C" fn(Component, *const c_uint, usize, *mut f64, usize) -> Status;
type DoStep3 = unsafe extern "C" fn(
    Component,
    f64,
    f64,
    bool,
    *mut bool,
    *mut bool,
    *mut bool,
    *mut f64,
) -> Status;

/// The FMI 3.0 co-simulation functions of one loaded library.
pub(crate) struct Api3 {
    instantiate: Instantiate3,
    enter_initialization_mode: EnterInitialization3,
    exit_initialization_mode: OneArg,
    terminate: OneArg,
    free_instance: FreeInstance,
    set_float64: SetFloat64,
    get_float64: GetFloat64,
    do_step: DoStep3,
}

/// The FMI 3.0 API of the library at `path`.
pub(crate) fn load3(path: &Path) -> Result<&'static Api3, FmuError> {
    static LOADED: OnceLock<Mutex<BTreeMap<PathBuf, &'static Api3>>> = OnceLock::new();
    load_once(&LOADED, path, |lib| {
        // SAFETY: each name with its FMI 3.0 type, as declared above.
        unsafe {
            Ok(Api3 {
                instantiate: symbol(lib, path, "fmi3InstantiateCoSimulation")?,
                enter_initialization_mode: symbol(lib, path, "fmi3EnterInitializationMode")?,
                exit_initialization_mode: symbol(lib, path, "fmi3ExitInitializationMode")?,
                terminate: symbol(lib, path, "fmi3Terminate")?,
                free_instance: symbol(lib, path, "fmi3FreeInstance")?,
                set_float64: symbol(lib, path, "fmi3SetFloat64")?,
                get_float64: symbol(lib, path, "fmi3GetFloat64")?,
                do_step: symbol(lib, path, "fmi3DoStep")?,
            })
        }
    })
}

impl Api3 {
    /// A co-simulation instance; null when the FMU refused. `env` must outlive it.
    pub(crate) fn instantiate(
        &self,
        name: &CStr,
        token: &CStr,
        resources: &CStr,
        env: &Env,
    ) -> Component {
        // SAFETY: valid C strings; no intermediate variables, no event mode, no early return;
        // the environment is `env`'s messages, which the caller keeps past fmi3FreeInstance.
        unsafe {
            (self.instantiate)(
                name.as_ptr(),
                token.as_ptr(),
                resources.as_ptr(),
                false,
                true,
                false,
                false,
                std::ptr::null(),
                0,
                &env.messages as *const Messages as *mut c_void,
                Some(log_message3),
                std::ptr::null(),
            )
        }
    }

    // SAFETY (each below): as for the FMI 2.0 calls.
    pub(crate) fn enter_initialization_mode(&self, c: Component, start: f64) -> Status {
        unsafe { (self.enter_initialization_mode)(c, false, 0.0, start, false, 0.0) }
    }
    pub(crate) fn exit_initialization_mode(&self, c: Component) -> Status {
        unsafe { (self.exit_initialization_mode)(c) }
    }
    pub(crate) fn terminate(&self, c: Component) -> Status {
        unsafe { (self.terminate)(c) }
    }
    pub(crate) fn free_instance(&self, c: Component) {
        unsafe { (self.free_instance)(c) }
    }
    pub(crate) fn set_float64(&self, c: Component, vr: &[c_uint], values: &[f64]) -> Status {
        assert_eq!(vr.len(), values.len());
        unsafe { (self.set_float64)(c, vr.as_ptr(), vr.len(), values.as_ptr(), values.len()) }
    }
    pub(crate) fn get_float64(&self, c: Component, vr: &[c_uint], values: &mut [f64]) -> Status {
        assert_eq!(vr.len(), values.len());
        unsafe { (self.get_float64)(c, vr.as_ptr(), vr.len(), values.as_mut_ptr(), values.len()) }
    }
    /// A step, and whether the FMU asked to end the simulation.
    pub(crate) fn do_step(&self, c: Component, at: f64, h: f64) -> (Status, bool) {
        let (mut event, mut terminate, mut early, mut last) = (false, false, false, 0.0);
        let s = unsafe {
            (self.do_step)(
                c,
                at,
                h,
                true,
                &mut event,
                &mut terminate,
                &mut early,
                &mut last,
            )
        };
        (s, terminate)
    }
}

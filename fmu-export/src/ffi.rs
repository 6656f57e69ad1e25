//! The FMI 2.0 and 3.0 co-simulation C API of an exported FMU: one library serves both (their
//! functions have their own prefixes), and every instance is a [`Session`] of the model its
//! resources name. Every `unsafe` of the crate is here, under these invariants:
//!
//! - an instance pointer is a `Box<Component>` leaked by an instantiate call and taken back
//!   only by its free call; an importer passes only live instances, and never calls one
//!   instance from two threads at once (FMI 2.0 §2.1.5, FMI 3.0 §2.2.6);
//! - arrays arrive with their lengths; a null array is read only when its length is 0;
//! - strings from the importer are NUL-terminated, read during the call and copied;
//! - no panic crosses into C: every entry point catches it, and the instance is then fatal;
//! - the FMI 2.0 logger is C-variadic: its message is a printf format, so `%` is doubled.

use crate::model::{ModelError, Session, RESOURCE_FILE};
use crate::Exported;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

const OK: c_int = 0;
const WARNING: c_int = 1;
const DISCARD: c_int = 2;
const ERROR: c_int = 3;
const FATAL: c_int = 4;

type Logger2 = unsafe extern "C" fn(
    env: *mut c_void,
    instance: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
    ...
);
type Logger3 = unsafe extern "C" fn(
    env: *mut c_void,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
);

/// FMI 2.0's `fmi2CallbackFunctions`.
#[repr(C)]
pub struct Callbacks2 {
    logger: Option<Logger2>,
    allocate_memory: *mut c_void,
    free_memory: *mut c_void,
    step_finished: *mut c_void,
    environment: *mut c_void,
}

#[derive(Clone, Copy)]
enum Logger {
    V2(Option<Logger2>, *mut c_void),
    V3(Option<Logger3>, *mut c_void),
}

impl Logger {
    fn emit(&self, instance: &CStr, status: c_int, message: &str) {
        let category: &CStr = if status >= ERROR {
            c"logStatusError"
        } else {
            c"logEvents"
        };
        let clean = |s: &str| CString::new(s.replace('\0', " ")).expect("no NUL left");
        match *self {
            Logger::V2(Some(f), env) => {
                let text = clean(&message.replace('%', "%%"));
                // SAFETY: the importer's logger, called as FMI 2.0 declares it, with
                // NUL-terminated strings that live through the call and no format argument
                // (the message has no conversion left).
                unsafe {
                    f(
                        env,
                        instance.as_ptr(),
                        status,
                        category.as_ptr(),
                        text.as_ptr(),
                    )
                }
            }
            Logger::V3(Some(f), env) => {
                let text = clean(message);
                // SAFETY: the importer's logger, called as FMI 3.0 declares it.
                unsafe { f(env, status, category.as_ptr(), text.as_ptr()) }
            }
            _ => {}
        }
    }
}

/// One instance.
struct Component {
    name: CString,
    exported: Exported,
    session: Session,
    logger: Logger,
    /// A panic happened inside: nothing but freeing the instance is safe to do.
    fatal: bool,
}

impl Component {
    fn log(&self, status: c_int, message: &str) {
        self.logger.emit(&self.name, status, message);
    }

    /// Back to the state after instantiation: a fresh session of the same model.
    fn reset(&mut self) -> Result<(), ModelError> {
        self.session = Session::new(self.exported.model()?);
        Ok(())
    }
}

/// Copy a NUL-terminated string of the importer's.
///
/// # Safety
/// `s` is null or points to a NUL-terminated string.
unsafe fn text(s: *const c_char) -> Option<String> {
    if s.is_null() {
        return None;
    }
    // SAFETY: by the contract above.
    Some(unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned())
}

/// A path of the importer's, its bytes as they are (a path need not be UTF-8).
///
/// # Safety
/// As [`text`].
unsafe fn path(s: *const c_char) -> Option<PathBuf> {
    use std::os::unix::ffi::OsStrExt;
    if s.is_null() {
        return None;
    }
    // SAFETY: by the contract of `text`.
    let bytes = unsafe { CStr::from_ptr(s) }.to_bytes();
    Some(PathBuf::from(std::ffi::OsStr::from_bytes(bytes)))
}

/// An array of the importer's that is null while its length says it holds something.
fn null_array(n: usize) -> ModelError {
    ModelError::Config(format!("a null array for {n} values"))
}

/// A slice of the importer's array; a null one of length 0 is empty.
///
/// # Safety
/// `p` is null or points to `n` values of `T` that stay valid through the call.
unsafe fn slice<'a, T>(p: *const T, n: usize) -> Result<&'a [T], ModelError> {
    match (n, p.is_null()) {
        (0, _) => Ok(&[]),
        (_, true) => Err(null_array(n)),
        // SAFETY: by the contract above.
        _ => Ok(unsafe { std::slice::from_raw_parts(p, n) }),
    }
}

/// # Safety
/// As [`slice`], writable.
unsafe fn slice_mut<'a, T>(p: *mut T, n: usize) -> Result<&'a mut [T], ModelError> {
    match (n, p.is_null()) {
        (0, _) => Ok(&mut []),
        (_, true) => Err(null_array(n)),
        // SAFETY: by the contract above.
        _ => Ok(unsafe { std::slice::from_raw_parts_mut(p, n) }),
    }
}

/// Run `f` on the instance behind `c`: its status, its error logged as one line, a panic
/// made fatal.
fn with(
    c: *mut c_void,
    call: &'static str,
    f: impl FnOnce(&mut Component) -> Result<(), ModelError>,
) -> c_int {
    if c.is_null() {
        return ERROR;
    }
    // SAFETY: a live instance of ours (the invariants above), used by one call at a time.
    let comp = unsafe { &mut *c.cast::<Component>() };
    if comp.fatal {
        return FATAL;
    }
    match catch_unwind(AssertUnwindSafe(|| f(comp))) {
        Ok(Ok(())) => OK,
        Ok(Err(e)) => {
            comp.log(ERROR, &format!("{call}: {e}"));
            ERROR
        }
        Err(panic) => {
            comp.fatal = true;
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_default();
            comp.log(FATAL, &format!("{call}: internal error: {what}"));
            FATAL
        }
    }
}

/// A step of the instance behind `c` from `t` over `h`: OK; or the model stopped (a
/// controller's safety stop), which is not a failure of the FMU but its request to end the
/// simulation: logged as a warning, `Stopped` returned for the caller to say so in its
/// version's terms; or an error.
fn step(c: *mut c_void, call: &'static str, t: f64, h: f64) -> Result<c_int, Stopped> {
    let mut stopped = false;
    let status = with(c, call, |m| {
        // A stopped model stays stopped: each later step says so again.
        let stepped = m.session.step(t, h);
        while let Some(note) = m.session.take_note() {
            m.log(OK, &note);
        }
        match stepped {
            Err(ModelError::Stopped(line)) => {
                m.log(WARNING, &format!("{call}: {line}"));
                stopped = true;
                Ok(())
            }
            other => other,
        }
    });
    if stopped && status == OK {
        Err(Stopped)
    } else {
        Ok(status)
    }
}

/// The model stopped in a step: the importer is to end the simulation.
struct Stopped;

/// A call this FMU does not offer: refused with a line that says why.
fn refuse(c: *mut c_void, call: &'static str, why: &'static str) -> c_int {
    with(c, call, |_| {
        Err(ModelError::Config(format!("not supported: {why}")))
    })
}

/// A new instance of the model in `resources`, if its token is `token`.
fn instantiate(
    name: Option<String>,
    token: Option<String>,
    resources: Result<PathBuf, String>,
    logger: Logger,
) -> *mut c_void {
    let name = CString::new(
        name.unwrap_or_else(|| "pantograph".into())
            .replace('\0', " "),
    )
    .expect("no NUL left");
    let made = catch_unwind(AssertUnwindSafe(|| -> Result<Component, String> {
        let dir = resources?;
        let path = dir.join(RESOURCE_FILE);
        let json = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let exported = Exported::from_json(&json).map_err(|e| e.to_string())?;
        let ours = exported.token();
        if token.as_deref() != Some(ours.as_str()) {
            return Err(format!(
                "instantiation token {} is not this FMU's {ours}: its {RESOURCE_FILE} \
                 belongs to another export",
                token.as_deref().unwrap_or("(none)")
            ));
        }
        let session = Session::new(exported.model().map_err(|e| e.to_string())?);
        Ok(Component {
            name: name.clone(),
            exported,
            session,
            logger,
            fatal: false,
        })
    }));
    match made {
        Ok(Ok(c)) => Box::into_raw(Box::new(c)).cast(),
        Ok(Err(e)) => {
            logger.emit(&name, ERROR, &format!("instantiate: {e}"));
            std::ptr::null_mut()
        }
        Err(_) => {
            logger.emit(&name, FATAL, "instantiate: internal error");
            std::ptr::null_mut()
        }
    }
}

/// Free an instance.
///
/// # Safety
/// `c` is null or an instance of ours not yet freed.
unsafe fn free(c: *mut c_void) {
    if !c.is_null() {
        // SAFETY: leaked by `instantiate`, freed once (the contract above).
        drop(unsafe { Box::from_raw(c.cast::<Component>()) });
    }
}

/// An FMI 2.0 resource location (`file:///dir`, `file:/dir`, `file://localhost/dir`, with
/// percent escapes) as a path.
pub fn uri_path(uri: &str) -> Option<PathBuf> {
    let rest = uri.strip_prefix("file:")?;
    let path = if let Some(p) = rest.strip_prefix("//localhost/") {
        format!("/{p}")
    } else if let Some(p) = rest.strip_prefix("///") {
        format!("/{p}")
    } else if rest.starts_with('/') && !rest.starts_with("//") {
        rest.to_owned()
    } else {
        return None;
    };
    from_percent(&path)
}

/// An FMI 2.0 resource location: a `file:` URI, or (as some importers pass) a plain absolute
/// path; otherwise what was passed, quoted.
fn resource_dir(location: Option<String>) -> Result<PathBuf, String> {
    let none = "no resource location: the FMU's configuration is in its resources/";
    let location = location.ok_or(none)?;
    if location.starts_with('/') {
        return Ok(PathBuf::from(location));
    }
    uri_path(&location).ok_or_else(|| {
        format!("resource location {location:?}: not a file: URI of a local directory")
    })
}

/// `path` with its percent escapes decoded.
fn from_percent(path: &str) -> Option<PathBuf> {
    let bytes = path.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            if let (Some(h), Some(l)) = (hex(bytes[i + 1]), hex(bytes[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(bytes[i]);
        i += 1;
    }
    use std::os::unix::ffi::OsStringExt;
    Some(PathBuf::from(std::ffi::OsString::from_vec(out)))
}

/// Read the Float64 values of `vrs` into `out`.
fn get_reals(s: &Session, vrs: &[u32], out: &mut [f64]) -> Result<(), ModelError> {
    for (vr, o) in vrs.iter().zip(out.iter_mut()) {
        *o = s.get(*vr)?;
    }
    Ok(())
}

fn set_reals(s: &mut Session, vrs: &[u32], values: &[f64]) -> Result<(), ModelError> {
    for (vr, v) in vrs.iter().zip(values) {
        s.set(*vr, *v)?;
    }
    Ok(())
}

/// A get or set of a type the FMU has no variable of: fine for none, else the first
/// reference is unknown.
fn no_variable(kind: &'static str, vrs: &[u32]) -> Result<(), ModelError> {
    match vrs.first() {
        None => Ok(()),
        Some(vr) => Err(ModelError::Config(format!(
            "no {kind} variable has value reference {vr}"
        ))),
    }
}

fn lengths_match(n_vr: usize, n_values: usize) -> Result<(), ModelError> {
    if n_vr == n_values {
        Ok(())
    } else {
        Err(ModelError::Config(format!(
            "{n_values} values for {n_vr} value references: every variable is a scalar"
        )))
    }
}

// ---- FMI 2.0 -------------------------------------------------------------------------------

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: *mut c_void,
    _logging_on: c_int,
    _n: usize,
    _categories: *const *const c_char,
) -> c_int {
    with(c, "fmi2SetDebugLogging", |_| Ok(()))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    guid: *const c_char,
    resource_location: *const c_char,
    functions: *const Callbacks2,
    _visible: c_int,
    _logging_on: c_int,
) -> *mut c_void {
    // SAFETY: FMI 2.0 passes its callbacks' struct, valid through this call; it is copied.
    let logger = match unsafe { functions.as_ref() } {
        Some(f) => Logger::V2(f.logger, f.environment),
        None => Logger::V2(None, std::ptr::null_mut()),
    };
    // SAFETY: NUL-terminated strings of the importer, or null.
    let (name, guid, location) =
        unsafe { (text(instance_name), text(guid), text(resource_location)) };
    if fmu_type != 1 {
        let n = CString::new(name.unwrap_or_default()).unwrap_or_default();
        logger.emit(
            &n,
            ERROR,
            "instantiate: a co-simulation FMU (fmuType 1): it has no model exchange",
        );
        return std::ptr::null_mut();
    }
    instantiate(name, guid, resource_dir(location), logger)
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: *mut c_void) {
    // SAFETY: FMI 2.0 frees each instance once.
    unsafe { free(c) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: *mut c_void,
    _tolerance_defined: c_int,
    _tolerance: f64,
    start: f64,
    _stop_defined: c_int,
    _stop: f64,
) -> c_int {
    with(c, "fmi2SetupExperiment", |m| m.session.setup(start))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: *mut c_void) -> c_int {
    with(c, "fmi2EnterInitializationMode", |m| {
        m.session.enter_initialisation()
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: *mut c_void) -> c_int {
    with(c, "fmi2ExitInitializationMode", |m| {
        m.session.exit_initialisation()
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: *mut c_void) -> c_int {
    with(c, "fmi2Terminate", |m| m.session.terminate())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: *mut c_void) -> c_int {
    with(c, "fmi2Reset", Component::reset)
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    values: *mut f64,
) -> c_int {
    // SAFETY: FMI 2.0 passes `n` references and room for `n` values.
    let (vrs, out) = unsafe { (slice(vr, n), slice_mut(values, n)) };
    with(c, "fmi2GetReal", |m| get_reals(&m.session, vrs?, out?))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    values: *const f64,
) -> c_int {
    // SAFETY: FMI 2.0 passes `n` references and `n` values.
    let (vrs, vals) = unsafe { (slice(vr, n), slice(values, n)) };
    with(c, "fmi2SetReal", |m| set_reals(&mut m.session, vrs?, vals?))
}

/// Gets and sets of the FMI 2.0 types the FMU has no variable of.
macro_rules! fmi2_none {
    ($($name:ident, $kind:literal, $ty:ty;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: *mut c_void, vr: *const u32, n: usize, _values: $ty) -> c_int {
            // SAFETY: FMI 2.0 passes `n` references.
            let vrs = unsafe { slice(vr, n) };
            with(c, stringify!($name), |_| no_variable($kind, vrs?))
        }
    )*};
}

fmi2_none! {
    fmi2GetInteger, "Integer", *mut c_int;
    fmi2GetBoolean, "Boolean", *mut c_int;
    fmi2GetString, "String", *mut *const c_char;
    fmi2SetInteger, "Integer", *const c_int;
    fmi2SetBoolean, "Boolean", *const c_int;
    fmi2SetString, "String", *const *const c_char;
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: *mut c_void,
    t: f64,
    h: f64,
    _no_set_state_prior: c_int,
) -> c_int {
    // FMI 2.0's way for a slave to end the simulation: Discard, then fmi2Terminated.
    step(c, "fmi2DoStep", t, h).unwrap_or(DISCARD)
}

/// What an FMU refuses, with the C signature FMI declares.
macro_rules! unsupported {
    ($($name:ident ( $($arg:ident : $ty:ty),* ) => $why:literal;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: *mut c_void $(, $arg: $ty)*) -> c_int {
            $(let _ = $arg;)*
            refuse(c, stringify!($name), $why)
        }
    )*};
}

unsupported! {
    fmi2GetFMUstate(s: *mut *mut c_void) => "this FMU cannot get or set its state";
    fmi2SetFMUstate(s: *mut c_void) => "this FMU cannot get or set its state";
    fmi2FreeFMUstate(s: *mut *mut c_void) => "this FMU cannot get or set its state";
    fmi2SerializedFMUstateSize(s: *mut c_void, size: *mut usize) => "this FMU cannot serialise its state";
    fmi2SerializeFMUstate(s: *mut c_void, out: *mut c_char, size: usize) => "this FMU cannot serialise its state";
    fmi2DeSerializeFMUstate(data: *const c_char, size: usize, s: *mut *mut c_void) => "this FMU cannot serialise its state";
    fmi2GetDirectionalDerivative(u: *const u32, nu: usize, k: *const u32, nk: usize, dk: *const f64, du: *mut f64) => "this FMU has no directional derivatives";
    fmi2EnterEventMode() => "this is a co-simulation FMU";
    fmi2NewDiscreteStates(info: *mut c_void) => "this is a co-simulation FMU";
    fmi2EnterContinuousTimeMode() => "this is a co-simulation FMU";
    fmi2CompletedIntegratorStep(no_prior: c_int, enter: *mut c_int, stop: *mut c_int) => "this is a co-simulation FMU";
    fmi2SetTime(t: f64) => "this is a co-simulation FMU";
    fmi2SetContinuousStates(x: *const f64, n: usize) => "this is a co-simulation FMU";
    fmi2GetDerivatives(dx: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi2GetEventIndicators(z: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi2GetContinuousStates(x: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi2GetNominalsOfContinuousStates(x: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi2SetRealInputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *const f64) => "this FMU takes no input derivatives";
    fmi2GetRealOutputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *mut f64) => "this FMU gives no output derivatives";
    fmi2CancelStep() => "its steps are never asynchronous";
}

/// fmi2StatusKind: fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime,
/// fmi2Terminated.
const LAST_SUCCESSFUL_TIME: c_int = 2;
const TERMINATED: c_int = 3;

/// The status of an asynchronous step: there is none.
macro_rules! fmi2_no_status {
    ($($name:ident, $ty:ty;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: *mut c_void, _kind: c_int, _value: $ty) -> c_int {
            let _ = with(c, stringify!($name), |_| Ok(()));
            DISCARD
        }
    )*};
}

fmi2_no_status! {
    fmi2GetStatus, *mut c_int;
    fmi2GetIntegerStatus, *mut c_int;
    fmi2GetStringStatus, *mut *const c_char;
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(c: *mut c_void, kind: c_int, value: *mut f64) -> c_int {
    if kind != LAST_SUCCESSFUL_TIME {
        return DISCARD;
    }
    // SAFETY: FMI 2.0 passes room for one value.
    let out = unsafe { slice_mut(value, 1) };
    with(c, "fmi2GetRealStatus", |m| {
        out?[0] = m.session.get(m.session.time_reference())?;
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: *mut c_void,
    kind: c_int,
    value: *mut c_int,
) -> c_int {
    if kind != TERMINATED {
        return DISCARD;
    }
    // SAFETY: FMI 2.0 passes room for one value.
    let out = unsafe { slice_mut(value, 1) };
    with(c, "fmi2GetBooleanStatus", |m| {
        out?[0] = c_int::from(m.session.stopped());
        Ok(())
    })
}

// ---- FMI 3.0 -------------------------------------------------------------------------------

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    c"3.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(
    c: *mut c_void,
    _logging_on: bool,
    _n: usize,
    _categories: *const *const c_char,
) -> c_int {
    with(c, "fmi3SetDebugLogging", |_| Ok(()))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    event_mode_used: bool,
    _early_return_allowed: bool,
    _required_intermediate: *const u32,
    _n_required_intermediate: usize,
    environment: *mut c_void,
    log_message: Option<Logger3>,
    _intermediate_update: *mut c_void,
) -> *mut c_void {
    let logger = Logger::V3(log_message, environment);
    // SAFETY: NUL-terminated strings of the importer, or null.
    let (name, token, resources) =
        unsafe { (text(instance_name), text(token), path(resource_path)) };
    if event_mode_used {
        let n = CString::new(name.unwrap_or_default()).unwrap_or_default();
        logger.emit(
            &n,
            ERROR,
            "instantiate: this FMU has no event mode (hasEventMode is false)",
        );
        return std::ptr::null_mut();
    }
    let resources = resources
        .ok_or_else(|| "no resource path: the FMU's configuration is in its resources/".into());
    instantiate(name, token, resources, logger)
}

/// An instantiation of an interface the FMU does not have: refused, and told.
///
/// # Safety
/// `name` is null or NUL-terminated.
unsafe fn no_interface(name: *const c_char, logger: Logger, what: &str) -> *mut c_void {
    // SAFETY: by the contract above.
    let name = unsafe { text(name) }.unwrap_or_default();
    let name = CString::new(name.replace('\0', " ")).expect("no NUL left");
    logger.emit(
        &name,
        ERROR,
        &format!("instantiate: a co-simulation FMU, without {what}"),
    );
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    instance_name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    environment: *mut c_void,
    log_message: Option<Logger3>,
) -> *mut c_void {
    let logger = Logger::V3(log_message, environment);
    // SAFETY: the importer's instance name, NUL-terminated or null.
    unsafe { no_interface(instance_name, logger, "model exchange") }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    instance_name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    environment: *mut c_void,
    log_message: Option<Logger3>,
    _clock_update: *mut c_void,
    _lock_preemption: *mut c_void,
    _unlock_preemption: *mut c_void,
) -> *mut c_void {
    let logger = Logger::V3(log_message, environment);
    // SAFETY: the importer's instance name, NUL-terminated or null.
    unsafe { no_interface(instance_name, logger, "scheduled execution") }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(c: *mut c_void) {
    // SAFETY: FMI 3.0 frees each instance once.
    unsafe { free(c) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterInitializationMode(
    c: *mut c_void,
    _tolerance_defined: bool,
    _tolerance: f64,
    start: f64,
    _stop_defined: bool,
    _stop: f64,
) -> c_int {
    with(c, "fmi3EnterInitializationMode", |m| {
        m.session.setup(start)?;
        m.session.enter_initialisation()
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ExitInitializationMode(c: *mut c_void) -> c_int {
    with(c, "fmi3ExitInitializationMode", |m| {
        m.session.exit_initialisation()
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Terminate(c: *mut c_void) -> c_int {
    with(c, "fmi3Terminate", |m| m.session.terminate())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Reset(c: *mut c_void) -> c_int {
    with(c, "fmi3Reset", Component::reset)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterStepMode(c: *mut c_void) -> c_int {
    with(c, "fmi3EnterStepMode", |m| m.session.in_step_mode())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    values: *mut f64,
    n_values: usize,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references and room for `n_values` values.
    let (vrs, out) = unsafe { (slice(vr, n), slice_mut(values, n_values)) };
    with(c, "fmi3GetFloat64", |m| {
        lengths_match(n, n_values)?;
        get_reals(&m.session, vrs?, out?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    values: *const f64,
    n_values: usize,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references and `n_values` values.
    let (vrs, vals) = unsafe { (slice(vr, n), slice(values, n_values)) };
    with(c, "fmi3SetFloat64", |m| {
        lengths_match(n, n_values)?;
        set_reals(&mut m.session, vrs?, vals?)
    })
}

/// Gets and sets of the FMI 3.0 types the FMU has no variable of.
macro_rules! fmi3_none {
    ($($name:ident, $kind:literal, $ty:ty;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: *mut c_void, vr: *const u32, n: usize, _values: $ty, _n_values: usize) -> c_int {
            // SAFETY: FMI 3.0 passes `n` references.
            let vrs = unsafe { slice(vr, n) };
            with(c, stringify!($name), |_| no_variable($kind, vrs?))
        }
    )*};
}

fmi3_none! {
    fmi3GetFloat32, "Float32", *mut f32;
    fmi3GetInt8, "Int8", *mut i8;
    fmi3GetUInt8, "UInt8", *mut u8;
    fmi3GetInt16, "Int16", *mut i16;
    fmi3GetUInt16, "UInt16", *mut u16;
    fmi3GetInt32, "Int32", *mut i32;
    fmi3GetUInt32, "UInt32", *mut u32;
    fmi3GetInt64, "Int64", *mut i64;
    fmi3GetUInt64, "UInt64", *mut u64;
    fmi3GetBoolean, "Boolean", *mut bool;
    fmi3GetString, "String", *mut *const c_char;
    fmi3SetFloat32, "Float32", *const f32;
    fmi3SetInt8, "Int8", *const i8;
    fmi3SetUInt8, "UInt8", *const u8;
    fmi3SetInt16, "Int16", *const i16;
    fmi3SetUInt16, "UInt16", *const u16;
    fmi3SetInt32, "Int32", *const i32;
    fmi3SetUInt32, "UInt32", *const u32;
    fmi3SetInt64, "Int64", *const i64;
    fmi3SetUInt64, "UInt64", *const u64;
    fmi3SetBoolean, "Boolean", *const bool;
    fmi3SetString, "String", *const *const c_char;
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBinary(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    _sizes: *mut usize,
    _values: *mut *const u8,
    _n_values: usize,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references.
    let vrs = unsafe { slice(vr, n) };
    with(c, "fmi3GetBinary", |_| no_variable("Binary", vrs?))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBinary(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    _sizes: *const usize,
    _values: *const *const u8,
    _n_values: usize,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references.
    let vrs = unsafe { slice(vr, n) };
    with(c, "fmi3SetBinary", |_| no_variable("Binary", vrs?))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetClock(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    _values: *mut bool,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references.
    let vrs = unsafe { slice(vr, n) };
    with(c, "fmi3GetClock", |_| no_variable("Clock", vrs?))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetClock(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    _values: *const bool,
) -> c_int {
    // SAFETY: FMI 3.0 passes `n` references.
    let vrs = unsafe { slice(vr, n) };
    with(c, "fmi3SetClock", |_| no_variable("Clock", vrs?))
}

#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn fmi3DoStep(
    c: *mut c_void,
    t: f64,
    h: f64,
    _no_set_state_prior: bool,
    event_handling_needed: *mut bool,
    terminate_simulation: *mut bool,
    early_return: *mut bool,
    last_successful_time: *mut f64,
) -> c_int {
    // FMI 3.0's way for an FMU to end the simulation: terminateSimulation.
    let (status, stopped) = match step(c, "fmi3DoStep", t, h) {
        Ok(status) => (status, false),
        Err(Stopped) => (OK, true),
    };
    let reached = if status == OK && !stopped { t + h } else { t };
    // SAFETY: FMI 3.0 passes these out-parameters, each null or writable.
    unsafe {
        for (p, v) in [
            (event_handling_needed, false),
            (terminate_simulation, stopped),
            (early_return, false),
        ] {
            if let Some(p) = p.as_mut() {
                *p = v;
            }
        }
        if let Some(p) = last_successful_time.as_mut() {
            *p = reached;
        }
    }
    status
}

unsupported! {
    fmi3EnterEventMode() => "this FMU has no event mode";
    fmi3GetNumberOfVariableDependencies(vr: u32, n: *mut usize) => "the dependencies are in its model description";
    fmi3GetVariableDependencies(dependent: u32, ed: *mut usize, independents: *mut u32, ei: *mut usize, kinds: *mut c_int, n: usize) => "the dependencies are in its model description";
    fmi3GetFMUState(s: *mut *mut c_void) => "this FMU cannot get or set its state";
    fmi3SetFMUState(s: *mut c_void) => "this FMU cannot get or set its state";
    fmi3FreeFMUState(s: *mut *mut c_void) => "this FMU cannot get or set its state";
    fmi3SerializedFMUStateSize(s: *mut c_void, size: *mut usize) => "this FMU cannot serialise its state";
    fmi3SerializeFMUState(s: *mut c_void, out: *mut u8, size: usize) => "this FMU cannot serialise its state";
    fmi3DeserializeFMUState(data: *const u8, size: usize, s: *mut *mut c_void) => "this FMU cannot serialise its state";
    fmi3GetDirectionalDerivative(u: *const u32, nu: usize, k: *const u32, nk: usize, seed: *const f64, ns: usize, out: *mut f64, no: usize) => "this FMU has no directional derivatives";
    fmi3GetAdjointDerivative(u: *const u32, nu: usize, k: *const u32, nk: usize, seed: *const f64, ns: usize, out: *mut f64, no: usize) => "this FMU has no adjoint derivatives";
    fmi3EnterConfigurationMode() => "this FMU has no structural parameters";
    fmi3ExitConfigurationMode() => "this FMU has no structural parameters";
    fmi3GetIntervalDecimal(vr: *const u32, n: usize, intervals: *mut f64, q: *mut c_int) => "this FMU has no clocks";
    fmi3GetIntervalFraction(vr: *const u32, n: usize, counters: *mut u64, resolutions: *mut u64, q: *mut c_int) => "this FMU has no clocks";
    fmi3GetShiftDecimal(vr: *const u32, n: usize, shifts: *mut f64) => "this FMU has no clocks";
    fmi3GetShiftFraction(vr: *const u32, n: usize, counters: *mut u64, resolutions: *mut u64) => "this FMU has no clocks";
    fmi3SetIntervalDecimal(vr: *const u32, n: usize, intervals: *const f64) => "this FMU has no clocks";
    fmi3SetIntervalFraction(vr: *const u32, n: usize, counters: *const u64, resolutions: *const u64) => "this FMU has no clocks";
    fmi3SetShiftDecimal(vr: *const u32, n: usize, shifts: *const f64) => "this FMU has no clocks";
    fmi3SetShiftFraction(vr: *const u32, n: usize, counters: *const u64, resolutions: *const u64) => "this FMU has no clocks";
    fmi3EvaluateDiscreteStates() => "this FMU has no event mode";
    fmi3UpdateDiscreteStates(a: *mut bool, b: *mut bool, d: *mut bool, e: *mut bool, f: *mut bool, g: *mut f64) => "this FMU has no event mode";
    fmi3EnterContinuousTimeMode() => "this is a co-simulation FMU";
    fmi3CompletedIntegratorStep(no_prior: bool, enter: *mut bool, stop: *mut bool) => "this is a co-simulation FMU";
    fmi3SetTime(t: f64) => "this is a co-simulation FMU";
    fmi3SetContinuousStates(x: *const f64, n: usize) => "this is a co-simulation FMU";
    fmi3GetContinuousStateDerivatives(x: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi3GetEventIndicators(z: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi3GetContinuousStates(x: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi3GetNominalsOfContinuousStates(x: *mut f64, n: usize) => "this is a co-simulation FMU";
    fmi3GetNumberOfEventIndicators(n: *mut usize) => "this is a co-simulation FMU";
    fmi3GetNumberOfContinuousStates(n: *mut usize) => "this is a co-simulation FMU";
    fmi3GetOutputDerivatives(vr: *const u32, n: usize, orders: *const i32, v: *mut f64, nv: usize) => "this FMU gives no output derivatives";
    fmi3ActivateModelPartition(clock: u32, t: f64) => "this FMU has no clocks";
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resource_uris_of_every_form_give_the_path() {
        for uri in [
            "file:///tmp/a%20b/resources",
            "file:/tmp/a%20b/resources",
            "file://localhost/tmp/a%20b/resources",
        ] {
            assert_eq!(
                uri_path(uri),
                Some(PathBuf::from("/tmp/a b/resources")),
                "{uri}"
            );
        }
        assert_eq!(uri_path("http://x/resources"), None);
        assert_eq!(uri_path("file://server/share"), None);
        // A stray % is kept as it is.
        assert_eq!(uri_path("file:///a%2"), Some(PathBuf::from("/a%2")));
    }
}

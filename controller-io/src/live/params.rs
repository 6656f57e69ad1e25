//! Gains as Foxglove parameters: read from the config, set from the Parameters panel, checked
//! against the configuration's bounds and queued for the loop.

use super::tap::GainRequest;
use controller::config::ControllerConfig;
use controller::gain_change::{self, GainRefused};
use foxglove::websocket::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder,
};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Mutex;

/// The Parameters capability: the running law's gains; a set is checked against the config's
/// bounds and queued for the loop, or refused with the reason (to the asking client).
pub(super) struct Gains {
    pub(super) cfg: Mutex<ControllerConfig>,
    /// Why every change is refused, when it is.
    pub(super) refused: Option<GainRefused>,
    pub(super) to_loop: SyncSender<GainRequest>,
}

impl Gains {
    pub(super) fn current(&self, names: &[String]) -> Vec<Parameter> {
        let cfg = self.cfg.lock().expect("gains lock");
        gain_change::live_gains(&cfg)
            .into_iter()
            .filter(|(n, _)| names.is_empty() || names.iter().any(|m| m == n))
            .map(|(n, v)| Parameter::float64(n, v))
            .collect()
    }

    pub(super) fn set_one(&self, p: &Parameter) -> Result<(), GainRefused> {
        if let Some(why) = &self.refused {
            return Err(why.clone());
        }
        let value = match &p.value {
            Some(ParameterValue::Float64(v)) => *v,
            Some(ParameterValue::Integer(i)) => *i as f64,
            other => {
                return Err(GainRefused::NotANumber {
                    name: p.name.clone(),
                    got: format!("{other:?}"),
                })
            }
        };
        let mut cfg = self.cfg.lock().expect("gains lock");
        let gains = gain_change::check(&cfg, &p.name, value)?;
        match self.to_loop.try_send(GainRequest {
            name: p.name.clone(),
            value,
        }) {
            Ok(()) => {
                cfg.gains = gains;
                Ok(())
            }
            Err(TrySendError::Full(_)) => Err(GainRefused::Busy),
            Err(TrySendError::Disconnected(_)) => Err(GainRefused::RunOver),
        }
    }
}

impl ParameterHandler for Gains {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        responder.respond(self.current(&names));
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        for p in &parameters {
            if let Err(why) = self.set_one(p) {
                tracing::warn!("live gain change {} refused: {why}", p.name);
                client.send_error(format!("{} not changed: {why}", p.name));
            }
        }
        // The values as they now stand (a refused one unchanged).
        let names: Vec<String> = parameters.into_iter().map(|p| p.name).collect();
        responder.respond(self.current(&names));
    }
}

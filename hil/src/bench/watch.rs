//! A minimal Foxglove WebSocket client for `hil bench`: it subscribes to every channel a live
//! view advertises and reads everything, counting messages, until asked to stop.

use anyhow::{Context, Result};
use futures_util::{SinkExt, StreamExt};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// A client reading a live view on its own thread.
#[derive(Debug)]
pub struct Watcher {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<u64>>,
}

impl Watcher {
    /// Connect to `url` (retrying for up to `wait` while the server starts) and read.
    pub fn start(url: String, wait: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?
                .block_on(watch(&url, wait, &flag))
        });
        Self { stop, thread }
    }

    /// Stop reading: the data messages received.
    pub fn finish(self) -> Result<u64> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.join().expect("watcher thread")
    }
}

async fn watch(url: &str, wait: Duration, stop: &AtomicBool) -> Result<u64> {
    let start = Instant::now();
    let mut ws = loop {
        let mut req = url.into_client_request()?;
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1, foxglove.websocket.v1".parse()?,
        );
        match tokio_tungstenite::connect_async(req).await {
            Ok((ws, _)) => break ws,
            Err(e) if start.elapsed() > wait => {
                return Err(e).with_context(|| format!("cannot connect to {url}"))
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    };
    let mut messages = 0;
    let mut next_id = 0u64;
    while !stop.load(Ordering::SeqCst) {
        let msg = match tokio::time::timeout(Duration::from_millis(100), ws.next()).await {
            Err(_) => continue,
            Ok(None) => break,
            Ok(Some(m)) => m,
        };
        match msg {
            Ok(Message::Text(text)) => {
                let v: serde_json::Value = serde_json::from_str(&text)?;
                if v["op"] == "advertise" {
                    let subs: Vec<serde_json::Value> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| {
                            next_id += 1;
                            serde_json::json!({"id": next_id, "channelId": c["id"]})
                        })
                        .collect();
                    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    ws.send(Message::text(sub.to_string())).await?;
                }
            }
            Ok(Message::Binary(b)) if b.first() == Some(&1) => messages += 1,
            Ok(_) => {}
            // The server went away with the run.
            Err(_) => break,
        }
    }
    Ok(messages)
}

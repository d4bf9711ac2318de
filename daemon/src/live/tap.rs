//! The recorder's hand-off to the live view: every message exactly as the log has it (the
//! same bytes, channel and log time), so the live view and the MCAP never disagree on an
//! encoding. Called on the recorder thread, never on the control thread; nothing here
//! blocks: a slow client loses its oldest messages, the log loses nothing.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use foxglove::{PartialMetadata, RawChannel};
use tokio::sync::broadcast;

use crate::record::recorder::TOPICS;

/// Topics a dashboard page gets at most `live.dashboard_rate_hz` of (the others all go,
/// except `/samples`, which only Foxglove clients get).
const DECIMATED: [bool; 5] = [false, true, false, false, true];
/// The `/events` topic.
const EVENTS: usize = 2;

/// One record for the dashboard pages: its topic and its JSON, as in the log.
#[derive(Debug, Clone)]
pub struct PageMessage {
    /// The topic (`/control`, `/events`, `/triggers`, `/truth`).
    pub topic: &'static str,
    /// The record's JSON.
    pub json: Arc<str>,
}

/// Events a page opened mid-run is given first.
pub const EVENT_HISTORY: usize = 200;

/// The run's latest events (their JSON), oldest first, for pages that open later.
pub type EventHistory = Arc<Mutex<VecDeque<Arc<str>>>>;

/// The recorder's end of the live view.
pub struct Tap {
    channels: Vec<Arc<RawChannel>>,
    pages: broadcast::Sender<PageMessage>,
    history: EventHistory,
    page_interval: Duration,
    last_page: [Option<Instant>; 5],
}

impl Tap {
    pub(super) fn new(
        channels: Vec<Arc<RawChannel>>,
        pages: broadcast::Sender<PageMessage>,
        history: EventHistory,
        page_rate_hz: f64,
    ) -> Tap {
        debug_assert_eq!(channels.len(), TOPICS.len());
        Tap {
            channels,
            pages,
            history,
            page_interval: Duration::from_secs_f64(1.0 / page_rate_hz),
            last_page: [None; 5],
        }
    }

    /// Publish a message just written to the log: `topic` is its channel (index in
    /// [`TOPICS`]), `log_ns` its log time, `bytes` its encoded payload.
    pub fn publish(&mut self, topic: usize, log_ns: u64, bytes: &[u8]) {
        let Some(channel) = self.channels.get(topic) else {
            return;
        };
        // The channel checks for subscribed clients first: without them this costs nothing.
        channel.log_with_meta(bytes, PartialMetadata::with_log_time(log_ns));
        if topic == 0 {
            return;
        }
        if topic == EVENTS {
            if let (Ok(json), Ok(mut h)) = (std::str::from_utf8(bytes), self.history.lock()) {
                if h.len() == EVENT_HISTORY {
                    h.pop_front();
                }
                h.push_back(json.into());
            }
        }
        if self.pages.receiver_count() == 0 {
            return;
        }
        if DECIMATED[topic] {
            let now = Instant::now();
            if self.last_page[topic].is_some_and(|t| now - t < self.page_interval) {
                return;
            }
            self.last_page[topic] = Some(now);
        }
        // The JSON topics are the recorder's serde_json output: always UTF-8.
        if let Ok(json) = std::str::from_utf8(bytes) {
            let _ = self.pages.send(PageMessage {
                topic: TOPICS[topic],
                json: json.into(),
            });
        }
    }
}

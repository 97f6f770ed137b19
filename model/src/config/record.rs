//! `record.toml`: what a recording keeps of each topic.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};
use crate::keys::Topic;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    /// The most messages a second recorded of a topic, by its key's suffix
    /// (`sensors/depth/image`); a topic not named is recorded whole.
    #[serde(default)]
    pub max_rate_hz: BTreeMap<String, f64>,
}

impl RecordConfig {
    /// The most messages a second of `topic` a recording keeps, if it is limited.
    pub fn max_rate_hz(&self, topic: Topic) -> Option<f64> {
        self.max_rate_hz.get(topic.suffix()).copied()
    }
}

impl Validate for RecordConfig {
    fn validate(&self, p: &mut Problems) {
        let at = KeyPath::root().key("max_rate_hz");
        for (suffix, rate_hz) in &self.max_rate_hz {
            if !Topic::ALL.iter().any(|t| t.suffix() == suffix) {
                let topics: Vec<&str> = Topic::ALL.iter().map(|t| t.suffix()).collect();
                p.push(
                    at.key(suffix),
                    format!("not a topic; the topics are {}", topics.join(", ")),
                );
            }
            p.positive(at.key(suffix), *rate_hz);
        }
    }
}

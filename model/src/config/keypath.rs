//! Key paths (`legs[2].hip_yaw_deg`) and finding their line in a TOML file.

use std::fmt;

use toml::de::{DeTable, DeValue};

/// One step of a key path.
#[derive(Debug, Clone, PartialEq)]
enum Segment {
    Key(String),
    Index(usize),
}

/// The path of a value inside a configuration file, printed as `legs[2].hip_yaw_deg`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct KeyPath(Vec<Segment>);

impl KeyPath {
    pub fn root() -> Self {
        Self::default()
    }

    /// This path extended by a table key.
    pub fn key(&self, key: &str) -> Self {
        let mut next = self.clone();
        next.0.push(Segment::Key(key.to_owned()));
        next
    }

    /// This path extended by an array index.
    pub fn index(&self, index: usize) -> Self {
        let mut next = self.clone();
        next.0.push(Segment::Index(index));
        next
    }
}

impl fmt::Display for KeyPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Segment::Key(k) if i == 0 => write!(f, "{k}")?,
                Segment::Key(k) => write!(f, ".{k}")?,
                Segment::Index(n) => write!(f, "[{n}]")?,
            }
        }
        Ok(())
    }
}

/// Split `legs[2].hip_yaw_deg` back into segments.
fn parse_segments(path: &str) -> Option<Vec<Segment>> {
    let mut segments = Vec::new();
    for part in path.split('.') {
        let mut rest = part;
        let key_end = rest.find('[').unwrap_or(rest.len());
        if key_end > 0 {
            segments.push(Segment::Key(rest[..key_end].to_owned()));
        }
        rest = &rest[key_end..];
        while let Some(stripped) = rest.strip_prefix('[') {
            let close = stripped.find(']')?;
            segments.push(Segment::Index(stripped[..close].parse().ok()?));
            rest = &stripped[close + 1..];
        }
    }
    Some(segments)
}

/// The 1-based line where the deepest existing prefix of `path` is written in `text`.
pub fn line_of_key(text: &str, path: &str) -> Option<usize> {
    let segments = parse_segments(path)?;
    let document = DeTable::parse(text).ok()?;
    let root = DeValue::Table(document.into_inner());
    let mut current = &root;
    let mut offset = None;
    for segment in &segments {
        let next = match segment {
            Segment::Key(k) => current.get(k.as_str()),
            Segment::Index(i) => current.get(*i),
        };
        match next {
            Some(v) => {
                offset = Some(v.span().start);
                current = v.get_ref();
            }
            None => break,
        }
    }
    offset.map(|o| text[..o.min(text.len())].matches('\n').count() + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prints_and_parses_paths() {
        let p = KeyPath::root().key("legs").index(2).key("hip_yaw_deg");
        assert_eq!(p.to_string(), "legs[2].hip_yaw_deg");
        assert_eq!(
            parse_segments("legs[2].hip_yaw_deg").unwrap(),
            vec![
                Segment::Key("legs".into()),
                Segment::Index(2),
                Segment::Key("hip_yaw_deg".into())
            ]
        );
    }

    #[test]
    fn finds_the_line_of_a_key() {
        let text = "a = 1\n\n[body]\nmass_kg = 3\n\n[[legs]]\nx = 1\n[[legs]]\nx = 2\n";
        assert_eq!(line_of_key(text, "a"), Some(1));
        assert_eq!(line_of_key(text, "body.mass_kg"), Some(4));
        assert_eq!(line_of_key(text, "legs[1].x"), Some(9));
        // A missing leaf falls back to its deepest existing parent.
        assert_eq!(line_of_key(text, "body.missing"), Some(3));
    }
}

//! Classic CAN 2.0A data frames (11-bit identifiers, up to 8 data bytes).

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("CAN identifier 0x{0:X} does not fit 11 bits")]
    Identifier(u32),
    #[error("{0} data bytes do not fit a classic CAN frame (at most 8)")]
    Length(usize),
}

/// A classic CAN data frame with an 11-bit identifier.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// The largest 11-bit identifier.
    pub const MAX_ID: u16 = 0x7FF;

    pub fn new(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        if id > u32::from(Self::MAX_ID) {
            return Err(FrameError::Identifier(id));
        }
        if data.len() > 8 {
            return Err(FrameError::Length(data.len()));
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(Self {
            id: id as u16,
            len: data.len() as u8,
            data: bytes,
        })
    }

    pub fn id(&self) -> u16 {
        self.id
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl std::fmt::Debug for CanFrame {
    /// As can-utils writes it: `181#27060000`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_keep_their_bytes_and_refuse_what_does_not_fit() {
        let f = CanFrame::new(0x181, &[0x27, 0x06]).unwrap();
        assert_eq!((f.id(), f.data(), f.len()), (0x181, &[0x27, 0x06][..], 2));
        assert_eq!(format!("{f:?}"), "181#2706");
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::Identifier(0x800))
        );
        assert_eq!(CanFrame::new(0x100, &[0; 9]), Err(FrameError::Length(9)));
        assert!(CanFrame::new(0x080, &[]).unwrap().is_empty());
    }
}

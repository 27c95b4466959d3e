//! The CDR encoding of ROS 2 messages (OMG DDS-XTypes 1.3, section 7.4; what rmw
//! implementations put in bags with `message_encoding` "cdr").
//!
//! A serialized message starts with a 4-byte encapsulation header: two bytes of
//! representation identifier, two of options (ignored). Identifiers:
//!
//! | id | meaning | byte order | largest alignment |
//! |---|---|---|---|
//! | `00 00` | CDR_BE (XCDR1) | big | 8 |
//! | `00 01` | CDR_LE (XCDR1) | little | 8 |
//! | `00 06` / `00 10` | CDR2_BE / D_CDR2_BE (XCDR2) | big | 4 |
//! | `00 07` / `00 11` | CDR2_LE / D_CDR2_LE (XCDR2) | little | 4 |
//!
//! After the header, every primitive of size s sits at an offset (counted from the end of
//! the header) that is a multiple of min(s, largest alignment). A string is a `uint32`
//! length that counts a terminating NUL, then the bytes and the NUL; a sequence is a
//! `uint32` count, then its elements. ROS message types are "final" (no member headers), so
//! XCDR2 differs from XCDR1 only in the alignment of 8-byte values.
//!
//! The reader never panics: every read is checked and a short or malformed buffer gives a
//! [`CdrError`] with the byte offset.

use std::fmt;

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Fewer bytes than the header or a field needs.
    #[error("truncated at byte {offset}: {what} needs {need} more bytes")]
    Truncated {
        /// Offset from the start of the message (header included).
        offset: usize,
        /// The field being read.
        what: &'static str,
        /// Bytes it needed beyond the end.
        need: usize,
    },
    /// An encapsulation identifier this reader does not know.
    #[error("unknown CDR encapsulation {0:02x} {1:02x}")]
    Encapsulation(u8, u8),
    /// A string that is not UTF-8 or lacks its terminating NUL.
    #[error("bad string at byte {offset}: {why}")]
    String {
        /// Offset of the string's length field.
        offset: usize,
        /// What is wrong.
        why: &'static str,
    },
    /// A sequence longer than the bytes left could hold.
    #[error("sequence at byte {offset} claims {count} elements, more than the message holds")]
    Length {
        /// Offset of the count field.
        offset: usize,
        /// The claimed count.
        count: u32,
    },
}

/// Byte order and alignment of an encapsulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Encoding {
    /// Little-endian.
    pub little_endian: bool,
    /// The largest alignment: 8 for XCDR1, 4 for XCDR2.
    pub max_align: usize,
}

impl Encoding {
    /// XCDR1 little-endian, what ROS 2's default middleware writes.
    pub const CDR_LE: Encoding = Encoding {
        little_endian: true,
        max_align: 8,
    };

    fn from_header(a: u8, b: u8) -> Result<Encoding, CdrError> {
        let (little_endian, max_align) = match (a, b) {
            (0, 0) => (false, 8),
            (0, 1) => (true, 8),
            (0, 6) | (0, 0x10) => (false, 4),
            (0, 7) | (0, 0x11) => (true, 4),
            _ => return Err(CdrError::Encapsulation(a, b)),
        };
        Ok(Encoding {
            little_endian,
            max_align,
        })
    }

    fn header(self) -> [u8; 4] {
        let id = match (self.little_endian, self.max_align) {
            (false, 8) => 0,
            (true, 8) => 1,
            (false, _) => 6,
            (true, _) => 7,
        };
        [0, id, 0, 0]
    }
}

/// Reads a CDR message field by field, in declaration order.
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    encoding: Encoding,
}

impl fmt::Debug for CdrReader<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CdrReader")
            .field("pos", &self.pos)
            .field("len", &self.body.len())
            .field("encoding", &self.encoding)
            .finish()
    }
}

/// Offset of the body in a message: the encapsulation header.
const HEADER_BYTES: usize = 4;

macro_rules! read_primitive {
    ($name:ident, $t:ty, $what:literal) => {
        #[doc = concat!("Reads one `", stringify!($t), "`.")]
        ///
        /// # Errors
        /// [`CdrError::Truncated`].
        pub fn $name(&mut self) -> Result<$t, CdrError> {
            const N: usize = std::mem::size_of::<$t>();
            let b: [u8; N] = self.take_aligned(N, $what)?;
            Ok(if self.encoding.little_endian {
                <$t>::from_le_bytes(b)
            } else {
                <$t>::from_be_bytes(b)
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Starts reading a message (header included).
    ///
    /// # Errors
    /// A message shorter than its header, or an unknown encapsulation.
    pub fn new(message: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        let Some((head, body)) = message.split_first_chunk::<HEADER_BYTES>() else {
            return Err(CdrError::Truncated {
                offset: 0,
                what: "the encapsulation header",
                need: HEADER_BYTES - message.len(),
            });
        };
        Ok(CdrReader {
            body,
            pos: 0,
            encoding: Encoding::from_header(head[0], head[1])?,
        })
    }

    /// The encapsulation of the message.
    #[must_use]
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Offset of the next read from the start of the message.
    #[must_use]
    pub fn offset(&self) -> usize {
        self.pos + HEADER_BYTES
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.encoding.max_align).max(1);
        self.pos = self.pos.div_ceil(a) * a;
    }

    fn take_aligned<const N: usize>(
        &mut self,
        size: usize,
        what: &'static str,
    ) -> Result<[u8; N], CdrError> {
        self.align(size);
        let end = self.pos.saturating_add(N);
        match self.body.get(self.pos..end) {
            Some(s) => {
                self.pos = end;
                // The slice has exactly N bytes.
                Ok(s.try_into().unwrap_or([0; N]))
            }
            None => Err(CdrError::Truncated {
                offset: self.offset(),
                what,
                need: end.saturating_sub(self.body.len()),
            }),
        }
    }

    read_primitive!(read_u8, u8, "a uint8");
    read_primitive!(read_u32, u32, "a uint32");
    read_primitive!(read_i32, i32, "an int32");
    read_primitive!(read_f32, f32, "a float32");
    read_primitive!(read_f64, f64, "a float64");

    /// Reads a string.
    ///
    /// # Errors
    /// Truncated, not UTF-8, or without its NUL.
    pub fn read_string(&mut self) -> Result<String, CdrError> {
        let at = {
            self.align(4);
            self.offset()
        };
        let len = self.read_u32()? as usize;
        if len == 0 {
            // Not allowed by the standard, written by some implementations for "".
            return Ok(String::new());
        }
        let end = self.pos.saturating_add(len);
        let Some(bytes) = self.body.get(self.pos..end) else {
            return Err(CdrError::Truncated {
                offset: self.offset(),
                what: "a string",
                need: end.saturating_sub(self.body.len()),
            });
        };
        self.pos = end;
        let Some((0, text)) = bytes.split_last() else {
            return Err(CdrError::String {
                offset: at,
                why: "no terminating NUL",
            });
        };
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::String {
            offset: at,
            why: "not UTF-8",
        })
    }

    /// Reads a sequence's count, checked against the bytes left for elements of
    /// `element_bytes` (at least 1).
    ///
    /// # Errors
    /// Truncated, or a count the message cannot hold.
    pub fn read_count(&mut self, element_bytes: usize) -> Result<usize, CdrError> {
        self.align(4);
        let at = self.offset();
        let count = self.read_u32()?;
        let left = self.body.len().saturating_sub(self.pos);
        if (count as usize).saturating_mul(element_bytes.max(1)) > left {
            return Err(CdrError::Length { offset: at, count });
        }
        Ok(count as usize)
    }

    /// Reads a `float32[]`.
    ///
    /// # Errors
    /// As [`CdrReader::read_count`] and [`CdrReader::read_f32`].
    pub fn read_f32_seq(&mut self) -> Result<Vec<f32>, CdrError> {
        let n = self.read_count(4)?;
        (0..n).map(|_| self.read_f32()).collect()
    }

    /// Reads a `float64[]`.
    ///
    /// # Errors
    /// As [`CdrReader::read_count`] and [`CdrReader::read_f64`].
    pub fn read_f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.read_count(8)?;
        (0..n).map(|_| self.read_f64()).collect()
    }

    /// Reads a `string[]`.
    ///
    /// # Errors
    /// As [`CdrReader::read_count`] and [`CdrReader::read_string`].
    pub fn read_string_seq(&mut self) -> Result<Vec<String>, CdrError> {
        let n = self.read_count(4)?;
        (0..n).map(|_| self.read_string()).collect()
    }
}

/// Writes a CDR message field by field (XCDR1 little-endian unless told otherwise).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    out: Vec<u8>,
    encoding: Encoding,
}

macro_rules! write_primitive {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Writes one `", stringify!($t), "`.")]
        pub fn $name(&mut self, v: $t) {
            self.align(std::mem::size_of::<$t>());
            if self.encoding.little_endian {
                self.out.extend_from_slice(&v.to_le_bytes());
            } else {
                self.out.extend_from_slice(&v.to_be_bytes());
            }
        }
    };
}

impl CdrWriter {
    /// A message in `encoding`.
    #[must_use]
    pub fn new(encoding: Encoding) -> CdrWriter {
        CdrWriter {
            out: encoding.header().to_vec(),
            encoding,
        }
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.encoding.max_align).max(1);
        let body = self.out.len() - HEADER_BYTES;
        let padded = body.div_ceil(a) * a;
        self.out.resize(padded + HEADER_BYTES, 0);
    }

    write_primitive!(write_u8, u8);
    write_primitive!(write_u32, u32);
    write_primitive!(write_i32, i32);
    write_primitive!(write_f32, f32);
    write_primitive!(write_f64, f64);

    /// Writes a string (length with the NUL, bytes, NUL).
    pub fn write_string(&mut self, s: &str) {
        self.write_u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    /// Writes a sequence's count.
    pub fn write_count(&mut self, n: usize) {
        self.write_u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// Writes raw bytes (a `uint8[]`'s elements, after its count).
    pub fn write_bytes(&mut self, bytes: &[u8]) {
        self.out.extend_from_slice(bytes);
    }

    /// The message.
    #[must_use]
    pub fn finish(self) -> Vec<u8> {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xcdr1_aligns_doubles_to_eight_and_xcdr2_to_four() {
        for (enc, want_len) in [
            (Encoding::CDR_LE, 4 + 4 + 4 + 8),
            (
                Encoding {
                    little_endian: true,
                    max_align: 4,
                },
                4 + 4 + 8,
            ),
        ] {
            let mut w = CdrWriter::new(enc);
            w.write_u32(7);
            w.write_f64(2.5);
            let bytes = w.finish();
            assert_eq!(bytes.len(), want_len);
            let mut r = CdrReader::new(&bytes).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(r.read_u32(), Ok(7));
            assert_eq!(r.read_f64(), Ok(2.5));
        }
    }

    #[test]
    fn big_endian_strings_and_sequences_round_trip() {
        let enc = Encoding {
            little_endian: false,
            max_align: 8,
        };
        let mut w = CdrWriter::new(enc);
        w.write_string("laser");
        w.write_count(2);
        w.write_f64(1.0);
        w.write_f64(-3.0);
        let bytes = w.finish();
        assert_eq!(&bytes[..4], &[0, 0, 0, 0]);
        assert_eq!(&bytes[4..8], &[0, 0, 0, 6]);
        let mut r = CdrReader::new(&bytes).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.read_string().as_deref(), Ok("laser"));
        assert_eq!(r.read_f64_seq(), Ok(vec![1.0, -3.0]));
    }

    #[test]
    fn short_or_lying_messages_are_errors_not_panics() {
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::Truncated { .. })
        ));
        assert_eq!(
            CdrReader::new(&[0, 9, 0, 0]).map(|_| ()),
            Err(CdrError::Encapsulation(0, 9))
        );
        // A sequence claiming a billion floats.
        let mut w = CdrWriter::new(Encoding::CDR_LE);
        w.write_u32(1_000_000_000);
        let bytes = w.finish();
        let mut r = CdrReader::new(&bytes).unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(
            r.read_f32_seq(),
            Err(CdrError::Length { offset: 4, .. })
        ));
        // A string without its NUL.
        let bytes = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        let mut r = CdrReader::new(&bytes).unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(r.read_string(), Err(CdrError::String { .. })));
        // Every truncation of a real message fails cleanly.
        let mut w = CdrWriter::new(Encoding::CDR_LE);
        w.write_string("frame");
        w.write_f64(1.0);
        let bytes = w.finish();
        for cut in 0..bytes.len() {
            let Ok(mut r) = CdrReader::new(&bytes[..cut]) else {
                continue;
            };
            let ok = r.read_string().and_then(|_| r.read_f64()).is_ok();
            assert!(!ok, "cut at {cut} read whole");
        }
    }
}

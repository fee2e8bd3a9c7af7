//! Decoding ROS 2 CDR payloads into the serde structs of [`crate::msg`], bounded by the
//! payload itself.
//!
//! The `cdr` crate (kept for encoding) allocates a string or byte sequence at its declared
//! length before it checks that the payload holds it: a 6 KB message declaring 4 GiB costs
//! 4 GiB. Here every length is checked against the bytes left before anything is allocated,
//! so decoding never allocates more than the payload's own size (plus serde's capped
//! pre-allocation of typed sequences).
//!
//! The format (classic OMG CDR, as ROS 2's rmw writes it): a 4-byte encapsulation header
//! (`00 00` big endian, `00 01` little endian; `00 02`/`00 03` are the parameter-list forms,
//! accepted with the same body rules), then the fields in declaration order; each primitive
//! aligned to its own size counted from the end of the header; `bool` one byte; strings a
//! `u32` length that counts a NUL terminator, then the bytes and the NUL; sequences a `u32`
//! count then the elements; fixed arrays the elements alone.

use serde::de::{self, DeserializeSeed, Deserializer, SeqAccess, Visitor};

/// Why a payload could not be decoded.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// The payload is under 4 bytes: no encapsulation header.
    #[error("shorter than its 4-byte encapsulation header")]
    NoHeader,
    /// The encapsulation header is not CDR (`0x0000`..=`0x0003`); carries its value.
    #[error("unknown CDR encapsulation {0:#06x}")]
    Encapsulation(u16),
    /// The payload ends before a field, its alignment padding or a declared length does.
    #[error("ends at byte {at} of {len}, {wanted} more expected")]
    Truncated {
        /// Offset of the read, in bytes from the payload's start (header included).
        at: usize,
        /// Length of the payload in bytes.
        len: usize,
        /// Bytes the read needed.
        wanted: u64,
    },
    /// A string does not end in a NUL or is not valid UTF-8.
    #[error("a string at byte {at} is not NUL-terminated UTF-8")]
    BadString {
        /// Offset of the string's bytes (after its length), from the payload's start.
        at: usize,
    },
    /// A string's length is 0, which cannot count its NUL terminator.
    #[error("a string at byte {at} declares length 0 (it must count its NUL)")]
    EmptyString {
        /// Offset of the string's bytes (after its length), from the payload's start.
        at: usize,
    },
    /// A `bool` byte is neither 0 nor 1.
    #[error("bool at byte {at} is {value}, not 0 or 1")]
    BadBool {
        /// Offset of the byte, from the payload's start.
        at: usize,
        /// The byte found.
        value: u8,
    },
    /// Anything else: serde's own errors, or a type CDR cannot drive (an enum, a map).
    #[error("{0}")]
    Message(String),
}

impl de::Error for DecodeError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        DecodeError::Message(msg.to_string())
    }
}

const HEADER_LEN: usize = 4;

/// Decodes one CDR payload (with its encapsulation header) as `T`. Trailing bytes (CDR pads
/// messages to 4 bytes) are allowed.
pub fn decode<'de, T: serde::Deserialize<'de>>(payload: &'de [u8]) -> Result<T, DecodeError> {
    if payload.len() < HEADER_LEN {
        return Err(DecodeError::NoHeader);
    }
    let representation = u16::from_be_bytes([payload[0], payload[1]]);
    let little_endian = match representation {
        0x0000 | 0x0002 => false,
        0x0001 | 0x0003 => true,
        other => return Err(DecodeError::Encapsulation(other)),
    };
    let mut reader = Reader { body: &payload[HEADER_LEN..], at: 0, little_endian };
    T::deserialize(&mut reader)
}

struct Reader<'de> {
    body: &'de [u8],
    /// Offset into `body` (alignment counts from here).
    at: usize,
    little_endian: bool,
}

impl<'de> Reader<'de> {
    fn left(&self) -> usize {
        self.body.len() - self.at
    }

    fn truncated(&self, wanted: u64) -> DecodeError {
        DecodeError::Truncated { at: self.at + HEADER_LEN, len: self.body.len() + HEADER_LEN, wanted }
    }

    /// The next `n` bytes, checked against what is left before anything else happens.
    fn take(&mut self, n: u64) -> Result<&'de [u8], DecodeError> {
        if n > self.left() as u64 {
            return Err(self.truncated(n));
        }
        let n = n as usize; // fits: at most left()
        let bytes = &self.body[self.at..self.at + n];
        self.at += n;
        Ok(bytes)
    }

    fn align(&mut self, size: usize) -> Result<(), DecodeError> {
        let pad = (size - self.at % size) % size;
        self.take(pad as u64).map(|_| ())
    }

    fn primitive<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        self.align(N)?;
        let mut raw: [u8; N] = self.take(N as u64)?.try_into().expect("take returned N bytes");
        if self.little_endian != cfg!(target_endian = "little") {
            raw.reverse();
        }
        Ok(raw)
    }

    fn length(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_ne_bytes(self.primitive::<4>()?))
    }

    fn string(&mut self) -> Result<&'de str, DecodeError> {
        let len = self.length()?;
        let at = self.at + HEADER_LEN;
        if len == 0 {
            return Err(DecodeError::EmptyString { at });
        }
        let bytes = self.take(u64::from(len))?;
        let (text, nul) = bytes.split_at(bytes.len() - 1);
        if nul != [0] {
            return Err(DecodeError::BadString { at });
        }
        std::str::from_utf8(text).map_err(|_| DecodeError::BadString { at })
    }

    fn byte_sequence(&mut self) -> Result<&'de [u8], DecodeError> {
        let len = self.length()?;
        self.take(u64::from(len))
    }
}

macro_rules! primitive {
    ($method:ident, $visit:ident, $ty:ty) => {
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
            visitor.$visit(<$ty>::from_ne_bytes(self.primitive::<{ std::mem::size_of::<$ty>() }>()?))
        }
    };
}

macro_rules! unsupported {
    ($($method:ident),*) => {$(
        fn $method<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, DecodeError> {
            Err(DecodeError::Message(concat!("CDR cannot drive serde's ", stringify!($method)).into()))
        }
    )*};
}

impl<'de> Deserializer<'de> for &mut Reader<'de> {
    type Error = DecodeError;

    primitive!(deserialize_i8, visit_i8, i8);
    primitive!(deserialize_i16, visit_i16, i16);
    primitive!(deserialize_i32, visit_i32, i32);
    primitive!(deserialize_i64, visit_i64, i64);
    primitive!(deserialize_u8, visit_u8, u8);
    primitive!(deserialize_u16, visit_u16, u16);
    primitive!(deserialize_u32, visit_u32, u32);
    primitive!(deserialize_u64, visit_u64, u64);
    primitive!(deserialize_f32, visit_f32, f32);
    primitive!(deserialize_f64, visit_f64, f64);

    // CDR is not self-describing: the target type drives every read.
    unsupported!(
        deserialize_any,
        deserialize_char,
        deserialize_option,
        deserialize_map,
        deserialize_identifier,
        deserialize_ignored_any
    );

    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        let at = self.at + HEADER_LEN;
        match self.take(1)?[0] {
            0 => visitor.visit_bool(false),
            1 => visitor.visit_bool(true),
            value => Err(DecodeError::BadBool { at, value }),
        }
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        visitor.visit_borrowed_str(self.string()?)
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        self.deserialize_str(visitor)
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        visitor.visit_borrowed_bytes(self.byte_sequence()?)
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        visitor.visit_unit()
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, DecodeError> {
        visitor.visit_unit()
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, DecodeError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DecodeError> {
        let count = self.length()?;
        // Every element takes at least one byte: a count beyond the bytes left is corrupt,
        // and refusing it here keeps serde's size hint honest.
        if count as usize > self.left() {
            return Err(self.truncated(u64::from(count)));
        }
        visitor.visit_seq(Elements { reader: self, left: count as usize })
    }

    fn deserialize_tuple<V: Visitor<'de>>(self, len: usize, visitor: V) -> Result<V::Value, DecodeError> {
        visitor.visit_seq(Elements { reader: self, left: len })
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, DecodeError> {
        self.deserialize_tuple(len, visitor)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DecodeError> {
        self.deserialize_tuple(fields.len(), visitor)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, DecodeError> {
        Err(DecodeError::Message("CDR enums are not used by graft's messages".into()))
    }

    fn is_human_readable(&self) -> bool {
        false
    }
}

struct Elements<'a, 'de> {
    reader: &'a mut Reader<'de>,
    left: usize,
}

impl<'de> SeqAccess<'de> for Elements<'_, 'de> {
    type Error = DecodeError;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, DecodeError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        seed.deserialize(&mut *self.reader).map(Some)
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.left)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{
        self, CameraInfo, Header, Image, PointCloud2, PointField, TfMessage, Time, TransformStamped,
    };

    #[test]
    fn decodes_what_the_cdr_crate_encodes_in_both_endiannesses() {
        let info = CameraInfo {
            header: Header { stamp: Time { sec: 7, nanosec: 9 }, frame_id: "left_optical".into() },
            width: 1242,
            height: 375,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.01],
            k: [721.5, 0.0, 609.5, 0.0, 721.5, 172.8, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        let le = msg::encode(&info).unwrap();
        assert_eq!(decode::<CameraInfo>(&le).unwrap(), info);
        let be = cdr::serialize::<_, _, cdr::CdrBe>(&info, cdr::Infinite).unwrap();
        assert_eq!(&be[..2], &[0, 0]);
        assert_eq!(decode::<CameraInfo>(&be).unwrap(), info);

        let cloud = PointCloud2 {
            fields: vec![PointField::float32("x", 0), PointField::float32("y", 4)],
            width: 2,
            height: 1,
            point_step: 8,
            row_step: 16,
            is_dense: true,
            data: (0..16).collect(),
            ..Default::default()
        };
        assert_eq!(decode::<PointCloud2>(&msg::encode(&cloud).unwrap()).unwrap(), cloud);
        let tf = TfMessage {
            transforms: vec![TransformStamped { child_frame_id: "velo".into(), ..Default::default() }; 3],
        };
        assert_eq!(decode::<TfMessage>(&msg::encode(&tf).unwrap()).unwrap(), tf);
    }

    #[test]
    fn a_byte_sequence_declaring_more_than_the_payload_is_refused_before_any_allocation() {
        let img = Image {
            encoding: "rgb8".into(),
            width: 1,
            height: 1,
            step: 3,
            data: vec![1, 2, 3],
            ..Default::default()
        };
        let mut bytes = msg::encode(&img).unwrap();
        // The data's u32 length sits right before its 3 bytes, the payload's last.
        let at = bytes.len() - 3 - 4;
        assert_eq!(&bytes[at..at + 4], &3u32.to_le_bytes());
        bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = decode::<Image>(&bytes).unwrap_err();
        assert!(matches!(err, DecodeError::Truncated { wanted: 0xffff_ffff, .. }), "{err}");
    }

    #[test]
    fn a_string_or_sequence_count_beyond_the_payload_is_an_error() {
        let mut bytes = msg::encode(&Header { stamp: Time::default(), frame_id: "cam".into() }).unwrap();
        bytes[12..16].copy_from_slice(&(1u32 << 31).to_le_bytes()); // the string's length
        assert!(matches!(decode::<Header>(&bytes), Err(DecodeError::Truncated { .. })));
        let mut tf = msg::encode(&TfMessage { transforms: vec![TransformStamped::default()] }).unwrap();
        tf[4..8].copy_from_slice(&u32::MAX.to_le_bytes()); // the sequence's count
        assert!(matches!(decode::<TfMessage>(&tf), Err(DecodeError::Truncated { .. })));
    }

    #[test]
    fn malformed_scalars_and_headers_are_errors() {
        assert_eq!(decode::<Header>(&[0, 1]), Err(DecodeError::NoHeader));
        assert_eq!(decode::<Header>(&[0, 9, 0, 0, 0, 0, 0, 0]), Err(DecodeError::Encapsulation(9)));
        let mut bytes = msg::encode(&Header { stamp: Time::default(), frame_id: "cam".into() }).unwrap();
        bytes[19] = b'x'; // the NUL
        assert!(matches!(decode::<Header>(&bytes), Err(DecodeError::BadString { .. })));
        let cloud = msg::encode(&PointCloud2::default()).unwrap();
        let mut bad = cloud.clone();
        let is_dense = bad.len() - 1; // the last field
        bad[is_dense] = 2;
        assert!(
            matches!(decode::<PointCloud2>(&bad), Err(DecodeError::BadBool { value: 2, .. })),
            "{:?}",
            decode::<PointCloud2>(&bad)
        );
        assert!(decode::<PointCloud2>(&cloud[..cloud.len() - 5]).is_err());
    }
}

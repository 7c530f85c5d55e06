//! The part of an MCAP file that is safe to hand to the `mcap` reader: whole records, and
//! chunks that decompress to the size they declare, with a matching CRC where they carry one
//! and whole records inside.
//!
//! Why: `mcap` 0.26 trusts the lengths it reads. A top-level record longer than the file, or a
//! corrupt LZ4 chunk whose inner record claims 2^59 bytes, makes it allocate that much and
//! abort the process (found by the parser fuzzer, `tests/tests/fuzz_parsers.rs`); its reader of
//! chunk contents sets no length limit. A recording is what the camera's replay reads at start
//! and what a user brings from another machine, so a damaged one must be an error or a
//! shorter replay, never a crash. Chunks are decompressed once more here; a replay reads its
//! file once, at start.

use std::io::Read;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OPCODE_FOOTER: u8 = 0x02;
const OPCODE_CHUNK: u8 = 0x06;
/// Opcode and length before every record's body.
const RECORD_HEAD: usize = 9;
/// The largest chunk a recording of this recorder holds: `chunk_kb` at most 64 MiB, plus the
/// message that overflows it (a view, well under 16 MiB).
pub const MAX_CHUNK_BYTES: u64 = 80 << 20;

/// How much of `bytes` the `mcap` reader may be given, and why it is less than all of it.
pub fn readable_prefix(bytes: &[u8]) -> (usize, Option<String>) {
    if !bytes.starts_with(MAGIC) {
        // The reader refuses it by its magic, without reading further.
        return (bytes.len(), None);
    }
    let mut at = MAGIC.len();
    while at < bytes.len() {
        let stop = |why: String| (at, Some(format!("at byte {at}: {why}")));
        let Some(head) = bytes.get(at..at + RECORD_HEAD) else {
            return stop("a record cut short".into());
        };
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        let remaining = (bytes.len() - at - RECORD_HEAD) as u64;
        if len > remaining {
            return stop(format!("a record of {len} bytes where {remaining} remain"));
        }
        let body = &bytes[at + RECORD_HEAD..at + RECORD_HEAD + len as usize];
        if opcode == OPCODE_FOOTER {
            // The last record: the end magic follows, which the reader checks (or not).
            return (bytes.len(), None);
        }
        if opcode == OPCODE_CHUNK
            && let Err(why) = check_chunk(body)
        {
            return stop(format!("a chunk that cannot be read: {why}"));
        }
        at += RECORD_HEAD + len as usize;
    }
    (bytes.len(), None)
}

/// A little-endian reader over a record's body.
struct Body<'a>(&'a [u8]);

impl<'a> Body<'a> {
    fn take(&mut self, n: u64) -> Result<&'a [u8], String> {
        if n > self.0.len() as u64 {
            return Err(format!("{n} bytes where {} remain", self.0.len()));
        }
        let (head, rest) = self.0.split_at(n as usize);
        self.0 = rest;
        Ok(head)
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
}

/// A chunk's body: times, uncompressed size and CRC, compression, records.
fn check_chunk(body: &[u8]) -> Result<(), String> {
    let mut b = Body(body);
    let _start_time = b.u64()?;
    let _end_time = b.u64()?;
    let size = b.u64()?;
    let crc = b.u32()?;
    let compression_len = b.u32()?;
    let compression = b.take(u64::from(compression_len))?;
    let records_len = b.u64()?;
    let records = b.take(records_len)?;
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "it declares {size} bytes, more than {MAX_CHUNK_BYTES}"
        ));
    }
    let plain = match compression {
        b"" => records.to_vec(),
        b"lz4" => {
            let mut out = Vec::new();
            lz4::Decoder::new(records)
                .and_then(|d| d.take(size + 1).read_to_end(&mut out))
                .map_err(|e| format!("LZ4: {e}"))?;
            out
        }
        other => {
            return Err(format!(
                "compression {:?}, expected none or \"lz4\"",
                String::from_utf8_lossy(other)
            ));
        }
    };
    if plain.len() as u64 != size {
        return Err(format!(
            "{} bytes decompressed, {size} declared",
            plain.len()
        ));
    }
    if crc != 0 && crc32fast::hash(&plain) != crc {
        return Err("its CRC does not match".into());
    }
    let mut inner = Body(&plain);
    while !inner.0.is_empty() {
        let _opcode = inner.take(1)?;
        let len = inner.u64()?;
        inner.take(len)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file: magic, then `records` as (opcode, body).
    fn file(records: &[(u8, Vec<u8>)]) -> Vec<u8> {
        let mut f = MAGIC.to_vec();
        for (op, body) in records {
            f.push(*op);
            f.extend_from_slice(&(body.len() as u64).to_le_bytes());
            f.extend_from_slice(body);
        }
        f
    }

    fn chunk(size: u64, crc: u32, compression: &[u8], records: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&size.to_le_bytes());
        b.extend_from_slice(&crc.to_le_bytes());
        b.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        b.extend_from_slice(compression);
        b.extend_from_slice(&(records.len() as u64).to_le_bytes());
        b.extend_from_slice(records);
        b
    }

    /// One inner record (opcode 5, a message) of `body`.
    fn inner(body: &[u8]) -> Vec<u8> {
        let mut r = vec![5u8];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    #[test]
    fn whole_records_and_sound_chunks_are_read_to_the_end() {
        let records = inner(b"hello");
        let mut f = file(&[
            (1, vec![0; 4]),
            (
                OPCODE_CHUNK,
                chunk(
                    records.len() as u64,
                    crc32fast::hash(&records),
                    b"",
                    &records,
                ),
            ),
        ]);
        assert_eq!(readable_prefix(&f), (f.len(), None));
        // A closed file: the footer, then the end magic.
        let closed = file(&[(OPCODE_FOOTER, vec![0; 20])]);
        f.extend_from_slice(&closed[MAGIC.len()..]);
        f.extend_from_slice(MAGIC);
        assert_eq!(readable_prefix(&f), (f.len(), None));
    }

    #[test]
    fn a_record_longer_than_the_file_ends_what_is_read_before_it() {
        let mut f = file(&[(1, vec![0; 4])]);
        let cut = f.len();
        f.push(2);
        f.extend_from_slice(&(1u64 << 60).to_le_bytes());
        let (len, why) = readable_prefix(&f);
        assert_eq!(len, cut);
        assert!(
            why.unwrap()
                .contains("a record of 1152921504606846976 bytes")
        );
    }

    #[test]
    fn a_chunk_whose_inner_record_claims_more_than_it_holds_is_not_read() {
        let mut records = inner(b"hello");
        records[1..9].copy_from_slice(&(1u64 << 59).to_le_bytes());
        let f = file(&[(OPCODE_CHUNK, chunk(records.len() as u64, 0, b"", &records))]);
        let (len, why) = readable_prefix(&f);
        assert_eq!(len, MAGIC.len());
        assert!(why.unwrap().contains("cannot be read"));
    }

    #[test]
    fn a_chunk_of_the_wrong_size_or_crc_or_an_unknown_compression_is_not_read() {
        let records = inner(b"hello");
        for c in [
            chunk(records.len() as u64 + 1, 0, b"", &records),
            chunk(records.len() as u64, 7, b"", &records),
            chunk(records.len() as u64, 0, b"zstd", &records),
            chunk(MAX_CHUNK_BYTES + 1, 0, b"lz4", &records),
            chunk(records.len() as u64, 0, b"lz4", b"not lz4"),
        ] {
            let f = file(&[(OPCODE_CHUNK, c)]);
            assert_eq!(readable_prefix(&f).0, MAGIC.len());
        }
    }
}

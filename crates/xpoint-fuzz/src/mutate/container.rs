//! Mutations that keep a container valid around a mutated part, so the parser inside it is
//! reached: zip members rebuilt with fresh checksums, the safetensors header with its length,
//! PNG chunks with their CRCs.

use std::io::{Cursor, Read, Write};

use rand::Rng;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

use super::{text, Mutator};

/// Mutates one member of a zip archive (or drops, duplicates or renames one) and writes the
/// archive again, stored, with valid checksums; plain byte mutations when it does not parse.
pub(super) fn mutate_zip_member(m: &mut Mutator, data: &mut Vec<u8>) {
    let Some(mut members) = read_members(data) else {
        m.bytes(data, &[]);
        return;
    };
    if members.is_empty() {
        m.bytes(data, &[]);
        return;
    }
    let i = m.index(members.len());
    match m.rng().random_range(0..8) {
        0 => {
            members.remove(i);
        }
        1 => {
            let copy = members[i].clone();
            members.push(copy);
        }
        2 => {
            let (name, _) = &mut members[i];
            let mut bytes = std::mem::take(name).into_bytes();
            m.bytes(&mut bytes, b"data.pkl/byteorder");
            *name = String::from_utf8_lossy(&bytes).into_owned();
        }
        _ => {
            let (_, body) = &mut members[i];
            for _ in 0..m.rng().random_range(1..=3) {
                m.bytes(body, &[]);
            }
        }
    }
    if let Some(rebuilt) = write_members(&members) {
        *data = rebuilt;
    }
}

fn read_members(data: &[u8]) -> Option<Vec<(String, Vec<u8>)>> {
    let mut zip = ZipArchive::new(Cursor::new(data)).ok()?;
    (0..zip.len())
        .map(|i| {
            let mut f = zip.by_index(i).ok()?;
            let mut body = Vec::new();
            f.read_to_end(&mut body).ok()?;
            Some((f.name().ok()?.to_string(), body))
        })
        .collect()
}

fn write_members(members: &[(String, Vec<u8>)]) -> Option<Vec<u8>> {
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    let opts = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    for (name, body) in members {
        zip.start_file(name.as_str(), opts).ok()?;
        zip.write_all(body).ok()?;
    }
    zip.finish().ok().map(Cursor::into_inner)
}

/// Mutates the JSON header of a safetensors file as text and mostly updates its length
/// prefix, or mutates the tensor bytes; plain byte mutations when there is no header.
pub(super) fn mutate_safetensors(m: &mut Mutator, data: &mut Vec<u8>) {
    let declared = data
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .and_then(|n| usize::try_from(n).ok())
        .filter(|&n| n <= data.len() - 8);
    let Some(n) = declared else {
        m.bytes(data, &[]);
        return;
    };
    if m.rng().random_bool(0.2) {
        let mut body = data.split_off(8 + n);
        m.bytes(&mut body, &[]);
        data.extend_from_slice(&body);
        return;
    }
    let body = data.split_off(8 + n);
    let mut header = data.split_off(8);
    for _ in 0..m.rng().random_range(1..=3) {
        text::mutate(m, &mut header);
    }
    if m.rng().random_bool(0.9) {
        data.clear();
        data.extend_from_slice(&(header.len() as u64).to_le_bytes());
    }
    data.extend_from_slice(&header);
    data.extend_from_slice(&body);
}

/// Rewrites the CRC of every complete chunk of a PNG file; other data is left alone.
pub(super) fn fix_png_crcs(data: &mut [u8]) {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !data.starts_with(SIGNATURE) {
        return;
    }
    let mut at = SIGNATURE.len();
    while let Some(len) = data
        .get(at..at + 4)
        .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]) as usize)
    {
        // Type and data, then the CRC over both.
        let Some(end) = at.checked_add(8 + len) else {
            return;
        };
        if end + 4 > data.len() {
            return;
        }
        let crc = crc32(&data[at + 4..end]);
        data[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
}

/// The CRC-32 of PNG and zip (reflected polynomial 0xEDB88320).
fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| {
        TABLE[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_of_the_check_string() {
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
    }

    #[test]
    fn zip_members_survive_a_rebuild() {
        let members = vec![
            ("a/data.pkl".to_string(), b"\x80\x02}q\x00.".to_vec()),
            ("a/byteorder".to_string(), b"little".to_vec()),
        ];
        let zip = write_members(&members).unwrap();
        assert_eq!(read_members(&zip).unwrap(), members);
        let mut m = Mutator::new(3, 1 << 16);
        let mut changed = 0;
        for _ in 0..50 {
            let mut data = zip.clone();
            mutate_zip_member(&mut m, &mut data);
            // Still an archive, with valid checksums.
            let back = read_members(&data).unwrap();
            changed += usize::from(back != members);
        }
        assert!(changed > 25, "{changed}");
    }

    #[test]
    fn safetensors_length_follows_the_header() {
        let header = br#"{"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut file = (header.len() as u64).to_le_bytes().to_vec();
        file.extend_from_slice(header);
        file.extend_from_slice(&1.0f32.to_le_bytes());
        let mut m = Mutator::new(5, 1 << 16);
        let mut consistent = 0;
        for _ in 0..100 {
            let mut data = file.clone();
            mutate_safetensors(&mut m, &mut data);
            let n = u64::from_le_bytes(data[..8].try_into().unwrap()) as usize;
            consistent +=
                usize::from(n + 8 <= data.len() && data.ends_with(&file[8 + header.len()..]));
        }
        assert!(consistent > 60, "{consistent}");
    }
}

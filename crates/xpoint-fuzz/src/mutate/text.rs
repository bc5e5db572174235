//! Mutations of YAML and JSON text that keep most of the document parseable, so the typed
//! parse and the checks behind it see odd values rather than syntax errors.

use rand::Rng;

use super::{splice_in, Mutator};

/// Numbers at the edges of what configs and lists hold: signs, overflow of every integer
/// width, float extremes and the YAML and JSON spellings of non-finite values.
const NUMBERS: [&str; 26] = [
    "0",
    "-0",
    "-1",
    "1",
    "0.5",
    "-0.0",
    "1e-320",
    "1e308",
    "-1e308",
    "1e309",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    ".nan",
    ".inf",
    "-.inf",
    "NaN",
];

/// Values that change a scalar's type.
const VALUES: [&str; 12] = [
    "null", "~", "[]", "{}", "true", "\"\"", "''", "[1, 2]", "{a: 1}", "[[]]", "\"x\"", "[0,0,0]",
];

/// Fragments that YAML and JSON parsers treat specially.
const TOKENS: [&str; 16] = [
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "\"",
    "'",
    "&a ",
    "*a",
    "<<: *a",
    "!!binary ",
    "\\u0000",
    "\t",
    "- ",
    "#",
];

/// One text mutation of `data`.
pub(super) fn mutate(m: &mut Mutator, data: &mut Vec<u8>) {
    if data.is_empty() {
        data.extend_from_slice(b"{}\n");
    }
    let max = m.max_len();
    match m.rng().random_range(0..8) {
        0 | 1 => {
            let with = NUMBERS[m.rng().random_range(0..NUMBERS.len())];
            if let Some((a, b)) = find_from(data, m.index(data.len()), number_at) {
                replace(data, a, b, with.as_bytes(), max);
            }
        }
        2 => {
            // The scalar after a `:` becomes a value of another type.
            let with = VALUES[m.rng().random_range(0..VALUES.len())];
            if let Some((a, b)) = find_from(data, m.index(data.len()), value_at) {
                replace(data, a, b, with.as_bytes(), max);
            }
        }
        3 => {
            let (a, b) = line_at(data, m.index(data.len()));
            let line = data[a..b].to_vec();
            splice_in(data, b, &line, max);
        }
        4 => {
            let (a, b) = line_at(data, m.index(data.len()));
            data.drain(a..b);
        }
        5 => {
            // Two keys trade names: misplaced and duplicated keys, unknown keys in a section.
            let first = find_from(data, m.index(data.len()), key_at);
            let second = find_from(data, m.index(data.len()), key_at);
            if let (Some(x), Some(y)) = (first, second) {
                let (x, y) = if x.0 <= y.0 { (x, y) } else { (y, x) };
                if x.1 <= y.0 {
                    let (kx, ky) = (data[x.0..x.1].to_vec(), data[y.0..y.1].to_vec());
                    replace(data, y.0, y.1, &kx, usize::MAX);
                    replace(data, x.0, x.1, &ky, usize::MAX);
                }
            }
        }
        6 => {
            let t = TOKENS[m.rng().random_range(0..TOKENS.len())];
            let at = m.rng().random_range(0..=data.len());
            splice_in(data, at, t.as_bytes(), max);
        }
        _ => {
            // Indentation moves a line to another section (YAML).
            let (a, _) = line_at(data, m.index(data.len()));
            if m.rng().random() {
                splice_in(data, a, b"  ", max);
            } else if data.get(a..a + 2) == Some(b"  ") {
                data.drain(a..a + 2);
            }
        }
    }
}

/// A byte range `start..end`.
type Span = (usize, usize);

/// The first span at or after `from` (wrapping around) that `at` finds.
fn find_from(data: &[u8], from: usize, at: fn(&[u8], usize) -> Option<Span>) -> Option<Span> {
    (from..data.len()).chain(0..from).find_map(|i| at(data, i))
}

/// A number starting at `i`: `-?digits(.digits)?(e[+-]?digits)?`, not inside a word.
fn number_at(data: &[u8], i: usize) -> Option<(usize, usize)> {
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'_' || b == b'.';
    if i > 0 && (word(data[i - 1]) || data[i - 1] == b'-') {
        return None;
    }
    let mut j = i + usize::from(data[i] == b'-');
    let digits = |j: &mut usize| {
        let s = *j;
        while *j < data.len() && data[*j].is_ascii_digit() {
            *j += 1;
        }
        *j > s
    };
    if !digits(&mut j) {
        return None;
    }
    if data.get(j) == Some(&b'.') {
        j += 1;
        digits(&mut j);
    }
    if matches!(data.get(j), Some(b'e' | b'E')) {
        let save = j;
        j += 1;
        if matches!(data.get(j), Some(b'+' | b'-')) {
            j += 1;
        }
        if !digits(&mut j) {
            j = save;
        }
    }
    Some((i, j))
}

/// The scalar after `: ` at `i`, up to the end of its line, a `,` or a closing bracket.
fn value_at(data: &[u8], i: usize) -> Option<(usize, usize)> {
    if data[i] != b':' || data.get(i + 1) != Some(&b' ') {
        return None;
    }
    let a = i + 2;
    let n = data[a..]
        .iter()
        .position(|&b| matches!(b, b'\n' | b',' | b'}' | b']'))
        .unwrap_or(data.len() - a);
    (n > 0).then_some((a, a + n))
}

/// The key that ends at the `:` at `i` (`name:` in YAML, `"name":` in JSON).
fn key_at(data: &[u8], i: usize) -> Option<(usize, usize)> {
    if data[i] != b':' {
        return None;
    }
    let key = |b: u8| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'"');
    let a = data[..i]
        .iter()
        .rposition(|&b| !key(b))
        .map_or(0, |p| p + 1);
    (a < i).then_some((a, i))
}

/// The line holding offset `i`, its newline included.
fn line_at(data: &[u8], i: usize) -> (usize, usize) {
    let a = data[..i]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    let b = data[i..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(data.len(), |p| i + p + 1);
    (a, b)
}

/// `data[a..b]` replaced by `with`, unless that would exceed `max` bytes.
fn replace(data: &mut Vec<u8>, a: usize, b: usize, with: &[u8], max: usize) {
    if data.len() - (b - a) + with.len() <= max {
        data.splice(a..b, with.iter().copied());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_numbers_values_keys_and_lines() {
        let t = b"a: 12.5e-3\nbb: [x-1, 7]\n\"c\": true\n";
        assert_eq!(find_from(t, 0, number_at), Some((3, 10)));
        // `x-1` is a word, not the number -1.
        assert_eq!(find_from(t, 11, number_at), Some((21, 22)));
        assert_eq!(find_from(t, 4, value_at), Some((15, 19)));
        assert_eq!(find_from(t, 0, key_at), Some((0, 1)));
        assert_eq!(find_from(t, 24, key_at), Some((24, 27)));
        assert_eq!(line_at(t, 12), (11, 24));
        assert_eq!(line_at(t, t.len() - 1), (24, t.len()));
    }
}

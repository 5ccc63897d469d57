//! Line plots written as PNG, with no font or system dependencies.
//!
//! A small raster canvas (8-bit palette), lines, a built-in 5x7 bitmap font (upper case, digits
//! and a few signs; lower case is drawn as upper case), and a PNG encoder (zlib stream with one
//! fixed-Huffman deflate block and run-length matches, CRC-32 and Adler-32 computed here).
//! Enough for the tau sweep's query rate and miss rate curves, readable by any image viewer.

use std::path::Path;

/// A palette colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Color {
    White = 0,
    Black = 1,
    Grid = 2,
    Blue = 3,
    Orange = 4,
    Red = 5,
    Green = 6,
    Grey = 7,
}

const PALETTE: [[u8; 3]; 8] = [
    [255, 255, 255],
    [20, 20, 20],
    [225, 225, 225],
    [31, 119, 180],
    [255, 127, 14],
    [214, 39, 40],
    [44, 160, 44],
    [110, 110, 110],
];

/// A fault writing a plot.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: cannot write the plot: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// One curve.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: Color,
    pub points: Vec<(f64, f64)>,
}

/// One panel: curves, and labelled horizontal / vertical reference lines (dashed).
#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub series: Vec<Series>,
    pub hlines: Vec<(f64, Color, String)>,
    pub vlines: Vec<(f64, Color, String)>,
    /// Show y values as percentages.
    pub percent: bool,
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![Color::White as u8; w * h],
        }
    }

    fn set(&mut self, x: i64, y: i64, c: Color) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            self.px[y as usize * self.w + x as usize] = c as u8;
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Color) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, c);
            }
        }
    }

    /// A line `width` pixels thick; `dash` > 0 draws dashes of that many pixels.
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: Color, width: i64, dash: usize) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let n = dx.abs().max(dy.abs()).ceil().max(1.0) as usize;
        for i in 0..=n {
            if dash > 0 && (i / dash) % 2 == 1 {
                continue;
            }
            let t = i as f64 / n as f64;
            let (x, y) = ((a.0 + t * dx).round() as i64, (a.1 + t * dy).round() as i64);
            for ox in 0..width {
                for oy in 0..width {
                    self.set(x + ox - width / 2, y + oy - width / 2, c);
                }
            }
        }
    }

    /// Text at (x, y) = its top-left corner, `scale` pixels per font pixel.
    fn text(&mut self, x: i64, y: i64, s: &str, c: Color, scale: i64) {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(rows) = glyph(ch.to_ascii_uppercase()) {
                for (ry, row) in rows.iter().enumerate() {
                    for rx in 0..5 {
                        if row & (0x10 >> rx) != 0 {
                            self.rect(
                                cx + rx * scale,
                                y + ry as i64 * scale,
                                cx + rx * scale + scale - 1,
                                y + ry as i64 * scale + scale - 1,
                                c,
                            );
                        }
                    }
                }
            }
            cx += 6 * scale;
        }
    }
}

fn text_width(s: &str, scale: i64) -> i64 {
    s.chars().count() as i64 * 6 * scale
}

#[rustfmt::skip]
fn glyph(c: char) -> Option<[u8; 7]> {
    Some(match c {
        ' ' => [0, 0, 0, 0, 0, 0, 0],
        '0' => [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110],
        '1' => [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110],
        '2' => [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111],
        '3' => [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110],
        '4' => [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010],
        '5' => [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110],
        '6' => [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110],
        '7' => [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000],
        '8' => [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110],
        '9' => [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100],
        '.' => [0, 0, 0, 0, 0, 0b01100, 0b01100],
        '-' => [0, 0, 0, 0b11111, 0, 0, 0],
        '+' => [0, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0],
        ':' => [0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0],
        '=' => [0, 0, 0b11111, 0, 0b11111, 0, 0],
        '(' => [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010],
        ')' => [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000],
        '/' => [0, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0],
        '%' => [0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011],
        ',' => [0, 0, 0, 0, 0b01100, 0b00100, 0b01000],
        '_' => [0, 0, 0, 0, 0, 0, 0b11111],
        '<' => [0b00010, 0b00100, 0b01000, 0b10000, 0b01000, 0b00100, 0b00010],
        '>' => [0b01000, 0b00100, 0b00010, 0b00001, 0b00010, 0b00100, 0b01000],
        'A' => [0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001],
        'B' => [0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110],
        'C' => [0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110],
        'D' => [0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100],
        'E' => [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111],
        'F' => [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000],
        'G' => [0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111],
        'H' => [0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001],
        'I' => [0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110],
        'J' => [0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100],
        'K' => [0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001],
        'L' => [0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111],
        'M' => [0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001],
        'N' => [0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001],
        'O' => [0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110],
        'P' => [0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000],
        'Q' => [0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101],
        'R' => [0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001],
        'S' => [0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110],
        'T' => [0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100],
        'U' => [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110],
        'V' => [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100],
        'W' => [0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010],
        'X' => [0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001],
        'Y' => [0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100],
        'Z' => [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111],
        _ => return None,
    })
}

/// "Nice" tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64, want: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / want.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 50 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64, percent: bool) -> String {
    let v = if percent { v * 100.0 } else { v };
    let s = if v == v.round() && v.abs() < 1e6 {
        format!("{v:.0}")
    } else if v.abs() >= 0.1 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    };
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    };
    if percent {
        format!("{s}%")
    } else {
        s
    }
}

/// Renders panels stacked vertically, sharing the x axis, as PNG bytes.
pub fn render(title: &str, x_label: &str, panels: &[Panel], w: usize, h: usize) -> Vec<u8> {
    let mut c = Canvas::new(w, h);
    let (left, right, top, bottom) = (90i64, 30i64, 50i64, 60i64);
    c.text(
        (w as i64 - text_width(title, 2)) / 2,
        14,
        title,
        Color::Black,
        2,
    );
    let np = panels.len().max(1) as i64;
    let gap = 46i64;
    let ph = (h as i64 - top - bottom - gap * (np - 1)) / np;
    let pw = w as i64 - left - right;
    // Shared x range.
    let xs: Vec<f64> = panels
        .iter()
        .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0)))
        .filter(|x| x.is_finite())
        .collect();
    let (mut x0, mut x1) = (
        xs.iter().cloned().fold(f64::INFINITY, f64::min),
        xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    if !x0.is_finite() || !x1.is_finite() {
        (x0, x1) = (0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    for (pi, p) in panels.iter().enumerate() {
        let py = top + pi as i64 * (ph + gap);
        let ys: Vec<f64> = p
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|q| q.1))
            .chain(p.hlines.iter().map(|l| l.0))
            .filter(|y| y.is_finite())
            .collect();
        let y0 = ys.iter().cloned().fold(0.0f64, f64::min);
        let mut y1 = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        if !y1.is_finite() || y1 <= y0 {
            y1 = y0 + 1.0;
        }
        y1 += (y1 - y0) * 0.08;
        let mx = |x: f64| left as f64 + (x - x0) / (x1 - x0) * pw as f64;
        let my = |y: f64| (py + ph) as f64 - (y - y0) / (y1 - y0) * ph as f64;
        // Grid and ticks.
        for t in ticks(y0, y1, 5) {
            let y = my(t);
            c.line((left as f64, y), ((left + pw) as f64, y), Color::Grid, 1, 0);
            let s = fmt_tick(t, p.percent);
            c.text(
                left - 8 - text_width(&s, 1),
                y as i64 - 3,
                &s,
                Color::Black,
                1,
            );
        }
        for t in ticks(x0, x1, 8) {
            let x = mx(t);
            c.line((x, py as f64), (x, (py + ph) as f64), Color::Grid, 1, 0);
            let s = fmt_tick(t, false);
            c.text(
                x as i64 - text_width(&s, 1) / 2,
                py + ph + 6,
                &s,
                Color::Black,
                1,
            );
        }
        // Frame.
        c.line(
            (left as f64, py as f64),
            ((left + pw) as f64, py as f64),
            Color::Black,
            1,
            0,
        );
        c.line(
            (left as f64, (py + ph) as f64),
            ((left + pw) as f64, (py + ph) as f64),
            Color::Black,
            1,
            0,
        );
        c.line(
            (left as f64, py as f64),
            (left as f64, (py + ph) as f64),
            Color::Black,
            1,
            0,
        );
        c.line(
            ((left + pw) as f64, py as f64),
            ((left + pw) as f64, (py + ph) as f64),
            Color::Black,
            1,
            0,
        );
        c.text(left, py - 18, &p.title, Color::Black, 2);
        // Reference lines.
        for (y, col, label) in &p.hlines {
            if y.is_finite() {
                let yy = my(*y);
                c.line((left as f64, yy), ((left + pw) as f64, yy), *col, 1, 6);
                c.text(
                    left + pw - text_width(label, 1) - 4,
                    yy as i64 - 10,
                    label,
                    *col,
                    1,
                );
            }
        }
        for (x, col, label) in &p.vlines {
            if x.is_finite() && *x >= x0 && *x <= x1 {
                let xx = mx(*x);
                c.line((xx, py as f64), (xx, (py + ph) as f64), *col, 1, 6);
                c.text(xx as i64 + 4, py + 4, label, *col, 1);
            }
        }
        // Curves, with a dot at each point.
        for s in &p.series {
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|q| q.0.is_finite() && q.1.is_finite())
                .map(|q| (mx(q.0), my(q.1)))
                .collect();
            for w2 in pts.windows(2) {
                c.line(w2[0], w2[1], s.color, 2, 0);
            }
            for q in &pts {
                c.rect(
                    q.0 as i64 - 2,
                    q.1 as i64 - 2,
                    q.0 as i64 + 2,
                    q.1 as i64 + 2,
                    s.color,
                );
            }
        }
        // Legend: right-aligned on the panel's title line, outside the plot area.
        let mut lx = left + pw;
        for s in p.series.iter().rev() {
            lx -= text_width(&s.label, 1) + 34;
            let ly = py - 14;
            c.line(
                (lx as f64, (ly + 3) as f64),
                ((lx + 22) as f64, (ly + 3) as f64),
                s.color,
                3,
                0,
            );
            c.text(lx + 28, ly, &s.label, Color::Black, 1);
        }
    }
    c.text(
        left + (pw - text_width(x_label, 2)) / 2,
        h as i64 - 26,
        x_label,
        Color::Black,
        2,
    );
    encode_png(&c)
}

/// Renders and writes a PNG file.
pub fn write_png(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    w: usize,
    h: usize,
) -> Result<(), PlotError> {
    let bytes = render(title, x_label, panels, w, h);
    std::fs::write(path, bytes).map_err(|source| PlotError::Io {
        path: path.display().to_string(),
        source,
    })
}

// ---- PNG ----

fn crc32_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    for (n, e) in t.iter_mut().enumerate() {
        let mut c = n as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
        *e = c;
    }
    t
}

fn crc32(table: &[u32; 256], parts: &[&[u8]]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for p in parts {
        for &b in *p {
            c = table[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
        }
    }
    c ^ 0xFFFF_FFFF
}

fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for chunk in data.chunks(5552) {
        for &x in chunk {
            a += x as u32;
            b += a;
        }
        a %= 65521;
        b %= 65521;
    }
    (b << 16) | a
}

struct Bits {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl Bits {
    fn put(&mut self, v: u32, n: u32) {
        self.acc |= (v as u64) << self.n;
        self.n += n;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }
    /// A Huffman code, most significant bit first.
    fn code(&mut self, code: u32, len: u32) {
        let rev = code.reverse_bits() >> (32 - len);
        self.put(rev, len);
    }
    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            self.out.push(self.acc as u8);
        }
        self.out
    }
}

fn lit(b: &mut Bits, s: u32) {
    match s {
        0..=143 => b.code(0x30 + s, 8),
        144..=255 => b.code(0x190 + s - 144, 9),
        256..=279 => b.code(s - 256, 7),
        _ => b.code(0xC0 + s - 280, 8),
    }
}

const LEN_BASE: [u32; 29] = [
    3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131,
    163, 195, 227, 258,
];
const LEN_EXTRA: [u32; 29] = [
    0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0,
];
const DIST_BASE: [u32; 30] = [
    1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537,
    2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577,
];
const DIST_EXTRA: [u32; 30] = [
    0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13,
    13,
];

fn put_match(b: &mut Bits, len: u32, dist: u32) {
    let li = LEN_BASE.iter().rposition(|&x| x <= len).unwrap_or(0);
    lit(b, 257 + li as u32);
    if LEN_EXTRA[li] > 0 {
        b.put(len - LEN_BASE[li], LEN_EXTRA[li]);
    }
    let di = DIST_BASE.iter().rposition(|&x| x <= dist).unwrap_or(0);
    b.code(di as u32, 5);
    if DIST_EXTRA[di] > 0 {
        b.put(dist - DIST_BASE[di], DIST_EXTRA[di]);
    }
}

/// zlib stream: one final fixed-Huffman block, matches at distance 1 and one row back.
fn zlib(data: &[u8], row: usize) -> Vec<u8> {
    let mut b = Bits {
        out: vec![0x78, 0x01],
        acc: 0,
        n: 0,
    };
    b.put(1, 1); // BFINAL
    b.put(1, 2); // BTYPE = fixed Huffman
    let mut i = 0usize;
    while i < data.len() {
        let max = (data.len() - i).min(258);
        let run = |d: usize| -> usize {
            if i < d || d > 32768 {
                return 0;
            }
            let mut n = 0;
            while n < max && data[i + n] == data[i + n - d] {
                n += 1;
            }
            n
        };
        let (l1, lr) = (run(1), run(row));
        let (len, dist) = if lr > l1 { (lr, row) } else { (l1, 1) };
        if len >= 3 {
            put_match(&mut b, len as u32, dist as u32);
            i += len;
        } else {
            lit(&mut b, data[i] as u32);
            i += 1;
        }
    }
    lit(&mut b, 256);
    let mut out = b.finish();
    out.extend_from_slice(&adler32(data).to_be_bytes());
    out
}

fn encode_png(c: &Canvas) -> Vec<u8> {
    let table = crc32_table();
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    let chunk = |out: &mut Vec<u8>, kind: &[u8; 4], body: &[u8]| {
        out.extend_from_slice(&(body.len() as u32).to_be_bytes());
        out.extend_from_slice(kind);
        out.extend_from_slice(body);
        out.extend_from_slice(&crc32(&table, &[kind, body]).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(c.w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(c.h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 3, 0, 0, 0]); // 8-bit, palette
    chunk(&mut out, b"IHDR", &ihdr);
    let plte: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    chunk(&mut out, b"PLTE", &plte);
    let mut raw = Vec::with_capacity((c.w + 1) * c.h);
    for y in 0..c.h {
        raw.push(0); // filter: none
        raw.extend_from_slice(&c.px[y * c.w..(y + 1) * c.w]);
    }
    chunk(&mut out, b"IDAT", &zlib(&raw, c.w + 1));
    chunk(&mut out, b"IEND", &[]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inflates a fixed-Huffman zlib stream (the subset `zlib` writes), to check the encoder.
    fn inflate_fixed(z: &[u8]) -> Vec<u8> {
        let d = &z[2..z.len() - 4];
        let mut pos = 0usize;
        let mut bit = |n: u32| -> u32 {
            let mut v = 0;
            for i in 0..n {
                let b = (d[pos / 8] >> (pos % 8)) & 1;
                v |= (b as u32) << i;
                pos += 1;
            }
            v
        };
        assert_eq!(bit(1), 1);
        assert_eq!(bit(2), 1);
        let mut out: Vec<u8> = Vec::new();
        loop {
            // read a fixed literal/length code, MSB first
            let mut code = 0u32;
            let mut len = 0;
            let sym = loop {
                code = (code << 1) | bit(1);
                len += 1;
                match len {
                    7 if code <= 0b0010111 => break code + 256,
                    8 if (0x30..=0xBF).contains(&code) => break code - 0x30,
                    8 if (0xC0..=0xC7).contains(&code) => break code - 0xC0 + 280,
                    9 if (0x190..=0x1FF).contains(&code) => break code - 0x190 + 144,
                    _ => {}
                }
                assert!(len < 9);
            };
            if sym < 256 {
                out.push(sym as u8);
            } else if sym == 256 {
                break;
            } else {
                let li = (sym - 257) as usize;
                let l = LEN_BASE[li] + bit(LEN_EXTRA[li]);
                let mut dc = 0;
                for _ in 0..5 {
                    dc = (dc << 1) | bit(1);
                }
                let di = dc as usize;
                let dist = (DIST_BASE[di] + bit(DIST_EXTRA[di])) as usize;
                for _ in 0..l {
                    let b = out[out.len() - dist];
                    out.push(b);
                }
            }
        }
        assert_eq!(
            u32::from_be_bytes(z[z.len() - 4..].try_into().unwrap()),
            adler32(&out)
        );
        out
    }

    #[test]
    fn deflate_round_trips() {
        let mut data = Vec::new();
        for i in 0..5000u32 {
            data.push(if i % 97 < 60 { 0 } else { (i % 7) as u8 });
        }
        data.extend(std::iter::repeat_n(3u8, 1000));
        data.extend((0..=255u8).cycle().take(700));
        let z = zlib(&data, 101);
        assert_eq!(inflate_fixed(&z), data);
        assert!(z.len() < data.len() / 2);
    }

    #[test]
    fn crc_matches_known_value() {
        // CRC-32 of "IEND" is the constant at the end of every PNG.
        assert_eq!(crc32(&crc32_table(), &[b"IEND"]), 0xAE42_6082);
        assert_eq!(adler32(b"Wikipedia"), 0x11E6_0398);
    }

    #[test]
    fn png_has_structure() {
        let p = Panel {
            title: "QUERY RATE".into(),
            series: vec![Series {
                label: "k=2".into(),
                color: Color::Blue,
                points: vec![(0.0, 1.0), (0.5, 0.4), (1.0, 0.1)],
            }],
            hlines: vec![(0.2, Color::Red, "target".into())],
            vlines: vec![],
            percent: true,
        };
        let png = render("SWEEP", "TAU", &[p.clone(), p], 640, 480);
        std::fs::write(std::env::temp_dir().join("bagger_plot_test.png"), &png).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&png[12..16], b"IHDR");
        assert_eq!(&png[png.len() - 8..png.len() - 4], b"IEND");
    }
}

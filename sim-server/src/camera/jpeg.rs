//! A baseline JPEG encoder for the cameras' frames: JFIF, YCbCr with 4:2:0
//! chroma (each chroma sample the mean of its 2 x 2 pixels), the Annex K
//! quantization tables scaled to a quality as the IJG's libjpeg scales
//! them, and the Annex K Huffman tables.
//!
//! It is written for speed on the simulator's frames, which are mostly
//! smooth ground and sky under a little sensor noise, so most quantized
//! coefficients are zero: the forward DCT is the AAN float transform (its
//! scale folded into the quantization), run on all eight columns of a block
//! at once; quantization multiplies by reciprocals; and the entropy coder
//! visits only the non-zero coefficients (a 64-bit mask of them), with a
//! 64-bit bit buffer. The body is compiled twice, for the baseline x86-64
//! target and with AVX2 (chosen at run time where the processor has it),
//! with no operation fused or reordered: the bytes are the same either way.

/// Encodes packed row-major RGB8 pixels (`width` x `height`) as a baseline
/// JPEG at `quality` (1 to 100).
pub fn encode(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>, String> {
    let (w, h) = (width as usize, height as usize);
    if width == 0 || height == 0 {
        return Err(format!(
            "a JPEG needs pixels: the image is {width} x {height}"
        ));
    }
    if width > 65_535 || height > 65_535 {
        return Err(format!(
            "a JPEG is at most 65535 pixels a side: the image is {width} x {height}"
        ));
    }
    // (Checked: on a 32-bit target the largest images overflow.)
    let needs = w.checked_mul(h).and_then(|n| n.checked_mul(3));
    if needs != Some(rgb.len()) {
        return Err(format!(
            "{} bytes for a {width} x {height} RGB8 image (it needs {})",
            rgb.len(),
            needs.map_or_else(|| "more than memory holds".to_string(), |n| n.to_string())
        ));
    }
    let tables = Tables::new(quality.clamp(1, 100));
    // A first guess (the suite's frames take about 0.4 bits a pixel).
    let mut out = Vec::with_capacity(w * h / 16 + 1024);
    write_headers(&mut out, &tables, width as u16, height as u16);
    scan(rgb, w, h, &tables, &mut out);
    out.extend_from_slice(&[0xFF, 0xD9]);
    Ok(out)
}

/// The scan, compiled with AVX2 where the processor has it.
fn scan(rgb: &[u8], w: usize, h: usize, tables: &Tables, out: &mut Vec<u8>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2, which is all the function
        // enables.
        return unsafe { scan_avx2(rgb, w, h, tables, out) };
    }
    scan_any(rgb, w, h, tables, out);
}

/// Natural (row-major) index of each zigzag position.
const ZIGZAG: [usize; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

/// The zigzag order in the transform's transposed output, where natural
/// index `v * 8 + u` lies at `u * 8 + v`.
const ZIGZAG_T: [usize; 64] = {
    let mut t = [0; 64];
    let mut i = 0;
    while i < 64 {
        t[i] = (ZIGZAG[i] % 8) * 8 + ZIGZAG[i] / 8;
        i += 1;
    }
    t
};

/// 1.5 * 2^23: added to a float under 2^22 in magnitude, the sum's low
/// mantissa bits are the float rounded to a whole number.
const ROUNDER: f32 = 12_582_912.0;

/// Annex K.1 quantization tables, row-major.
const LUMA_Q: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113,
    92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];
const CHROMA_Q: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// Annex K.3 Huffman tables: code counts by length (1 to 16), then the
/// symbols.
const DC_LUMA_BITS: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
const DC_CHROMA_BITS: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
const DC_VALUES: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
const AC_LUMA_BITS: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7D];
const AC_LUMA_VALUES: [u8; 162] = [
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xA1, 0x08, 0x23, 0x42, 0xB1, 0xC1, 0x15, 0x52, 0xD1, 0xF0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0A, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2A, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7,
    0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3, 0xC4, 0xC5,
    0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA, 0xE1, 0xE2,
    0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF1, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
];
const AC_CHROMA_BITS: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
const AC_CHROMA_VALUES: [u8; 162] = [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xA1, 0xB1, 0xC1, 0x09, 0x23, 0x33, 0x52, 0xF0,
    0x15, 0x62, 0x72, 0xD1, 0x0A, 0x16, 0x24, 0x34, 0xE1, 0x25, 0xF1, 0x17, 0x18, 0x19, 0x1A, 0x26,
    0x27, 0x28, 0x29, 0x2A, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5,
    0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3,
    0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA,
    0xE2, 0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
];

/// The AAN transform's scale of each frequency (`sqrt(2) cos(k pi / 16)`,
/// 1 for k = 0).
const AAN_SCALE: [f32; 8] = [
    1.0,
    1.387_039_8,
    1.306_563,
    1.175_875_6,
    1.0,
    0.785_694_96,
    0.541_196_1,
    0.275_899_38,
];

/// A Huffman code: its bits (right-aligned) and length, by symbol.
#[derive(Clone, Copy)]
struct Code {
    bits: u16,
    len: u8,
}

/// A Huffman table's codes by symbol (Annex C: canonical codes in order
/// of length).
fn codes(bits: &[u8; 16], values: &[u8]) -> [Code; 256] {
    let mut out = [Code { bits: 0, len: 0 }; 256];
    let mut code = 0u16;
    let mut k = 0;
    for (i, &count) in bits.iter().enumerate() {
        for _ in 0..count {
            out[values[k] as usize] = Code {
                bits: code,
                len: i as u8 + 1,
            };
            code += 1;
            k += 1;
        }
        code <<= 1;
    }
    out
}

/// One component's quantization (as written, zigzag order) and
/// Huffman codes.
struct Component {
    /// The table written in the header, in zigzag order.
    q_zigzag: [u8; 64],
    /// For the transform's output (transposed: index `u * 8 + v` holds
    /// horizontal frequency `u`, vertical `v`): 1 / (its quantizer times
    /// the AAN scale of both frequencies times 8).
    recip: [f32; 64],
    dc: [Code; 256],
    ac: [Code; 256],
}

/// Both components' tables at one quality.
struct Tables {
    luma: Component,
    chroma: Component,
}

impl Tables {
    fn new(quality: u8) -> Tables {
        // The IJG's scaling of the Annex K tables.
        let q = quality as u32;
        let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
        let component = |base: &[u16; 64], dc: [Code; 256], ac: [Code; 256]| {
            let natural: [u32; 64] =
                std::array::from_fn(|k| ((base[k] as u32 * scale + 50) / 100).clamp(1, 255));
            Component {
                q_zigzag: std::array::from_fn(|i| natural[ZIGZAG[i]] as u8),
                recip: std::array::from_fn(|t| {
                    let (u, v) = (t / 8, t % 8);
                    1.0 / (natural[v * 8 + u] as f32 * AAN_SCALE[u] * AAN_SCALE[v] * 8.0)
                }),
                dc,
                ac,
            }
        };
        Tables {
            luma: component(
                &LUMA_Q,
                codes(&DC_LUMA_BITS, &DC_VALUES),
                codes(&AC_LUMA_BITS, &AC_LUMA_VALUES),
            ),
            chroma: component(
                &CHROMA_Q,
                codes(&DC_CHROMA_BITS, &DC_VALUES),
                codes(&AC_CHROMA_BITS, &AC_CHROMA_VALUES),
            ),
        }
    }
}

/// SOI, JFIF, the quantization tables, the frame (three components, luma
/// sampled 2 x 2), the Huffman tables and the scan header.
fn write_headers(out: &mut Vec<u8>, tables: &Tables, width: u16, height: u16) {
    out.extend_from_slice(&[0xFF, 0xD8]);
    out.extend_from_slice(&[
        0xFF, 0xE0, 0, 16, b'J', b'F', b'I', b'F', 0, 1, 1, 0, 0, 1, 0, 1, 0, 0,
    ]);
    out.extend_from_slice(&[0xFF, 0xDB, 0, 132, 0]);
    out.extend_from_slice(&tables.luma.q_zigzag);
    out.push(1);
    out.extend_from_slice(&tables.chroma.q_zigzag);
    out.extend_from_slice(&[0xFF, 0xC0, 0, 17, 8]);
    out.extend_from_slice(&height.to_be_bytes());
    out.extend_from_slice(&width.to_be_bytes());
    out.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
    let huffman: [(u8, &[u8; 16], &[u8]); 4] = [
        (0x00, &DC_LUMA_BITS, &DC_VALUES),
        (0x10, &AC_LUMA_BITS, &AC_LUMA_VALUES),
        (0x01, &DC_CHROMA_BITS, &DC_VALUES),
        (0x11, &AC_CHROMA_BITS, &AC_CHROMA_VALUES),
    ];
    let len = 2 + huffman.iter().map(|(_, _, v)| 17 + v.len()).sum::<usize>();
    out.extend_from_slice(&[0xFF, 0xC4]);
    out.extend_from_slice(&(len as u16).to_be_bytes());
    for (class, bits, values) in huffman {
        out.push(class);
        out.extend_from_slice(bits);
        out.extend_from_slice(values);
    }
    out.extend_from_slice(&[0xFF, 0xDA, 0, 12, 3, 1, 0x00, 2, 0x11, 3, 0x11, 0, 63, 0]);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn scan_avx2(rgb: &[u8], w: usize, h: usize, tables: &Tables, out: &mut Vec<u8>) {
    scan_any(rgb, w, h, tables, out);
}

/// Eight lanes of the transform: one row (or column) of a block.
type Lanes = [f32; 8];

#[inline(always)]
fn lanes(f: impl Fn(usize) -> f32) -> Lanes {
    std::array::from_fn(f)
}

/// The AAN forward DCT (the IJG's `jfdctflt`) along the eight rows of
/// `b`, each lane a column: frequency `k` of every column into `b[k]`,
/// scaled by `AAN_SCALE[k]` (and 8 over both passes).
#[inline(always)]
fn fdct_rows(b: &mut [Lanes; 8]) {
    // A column per iteration: the loop vectorises, a lane a column
    // (indexing every row by `i` is the shape it needs).
    #[allow(clippy::needless_range_loop)]
    for i in 0..8 {
        let tmp0 = b[0][i] + b[7][i];
        let tmp7 = b[0][i] - b[7][i];
        let tmp1 = b[1][i] + b[6][i];
        let tmp6 = b[1][i] - b[6][i];
        let tmp2 = b[2][i] + b[5][i];
        let tmp5 = b[2][i] - b[5][i];
        let tmp3 = b[3][i] + b[4][i];
        let tmp4 = b[3][i] - b[4][i];
        // Even part.
        let tmp10 = tmp0 + tmp3;
        let tmp13 = tmp0 - tmp3;
        let tmp11 = tmp1 + tmp2;
        let tmp12 = tmp1 - tmp2;
        b[0][i] = tmp10 + tmp11;
        b[4][i] = tmp10 - tmp11;
        let z1 = (tmp12 + tmp13) * std::f32::consts::FRAC_1_SQRT_2;
        b[2][i] = tmp13 + z1;
        b[6][i] = tmp13 - z1;
        // Odd part.
        let tmp10 = tmp4 + tmp5;
        let tmp11 = tmp5 + tmp6;
        let tmp12 = tmp6 + tmp7;
        let z5 = (tmp10 - tmp12) * 0.382_683_43;
        let z2 = tmp10 * 0.541_196_1 + z5;
        let z4 = tmp12 * 1.306_563 + z5;
        let z3 = tmp11 * std::f32::consts::FRAC_1_SQRT_2;
        let z11 = tmp7 + z3;
        let z13 = tmp7 - z3;
        b[5][i] = z13 + z2;
        b[3][i] = z13 - z2;
        b[1][i] = z11 + z4;
        b[7][i] = z11 - z4;
    }
}

/// The quantized coefficients of the 8 x 8 samples `b` (level-shifted),
/// in zigzag order, and the mask of the non-zero ones (bit `i` for
/// zigzag position `i`).
#[inline(always)]
fn transform(mut b: [Lanes; 8], recip: &[f32; 64]) -> ([i32; 64], u64) {
    // Down the columns, then (transposed) along the rows: `b[u][v]` ends
    // as horizontal frequency `u`, vertical `v`.
    fdct_rows(&mut b);
    let mut t: [Lanes; 8] = std::array::from_fn(|c| lanes(|r| b[r][c]));
    fdct_rows(&mut t);
    let flat = t.as_flattened();
    // Rounded to the nearest, ties to even: adding 1.5 * 2^23 leaves the
    // rounded value (here well within 2^22) in the low bits of the sum
    // (two instructions that vectorise, where `as` saturates with
    // branches).
    let q: [i32; 64] = std::array::from_fn(|k| {
        (flat[k] * recip[k] + ROUNDER).to_bits() as i32 - ROUNDER.to_bits() as i32
    });
    let mut zz = [0i32; 64];
    let mut mask = 0u64;
    for (i, z) in zz.iter_mut().enumerate() {
        let v = q[ZIGZAG_T[i]];
        *z = v;
        mask |= u64::from(v != 0) << i;
    }
    (zz, mask)
}

/// The entropy-coded bits, MSB first, with a zero byte stuffed after each
/// 0xFF.
struct Bits<'a> {
    out: &'a mut Vec<u8>,
    acc: u64,
    /// Bits held in `acc` (fewer than 32 between calls).
    n: u32,
}

impl Bits<'_> {
    /// Appends the low `len` bits of `bits` (`len` at most 32).
    #[inline(always)]
    fn put(&mut self, bits: u32, len: u32) {
        self.acc = (self.acc << len) | u64::from(bits);
        self.n += len;
        if self.n >= 32 {
            self.n -= 32;
            let word = (self.acc >> self.n) as u32;
            // A byte of 0xFF is a zero byte of the complement.
            let x = !word;
            if (x.wrapping_sub(0x0101_0101) & !x & 0x8080_8080) == 0 {
                self.out.extend_from_slice(&word.to_be_bytes());
            } else {
                for byte in word.to_be_bytes() {
                    self.push(byte);
                }
            }
        }
    }

    /// Writes one byte, and a zero byte after it where it is 0xFF.
    #[inline(always)]
    fn push(&mut self, byte: u8) {
        self.out.push(byte);
        if byte == 0xFF {
            self.out.push(0);
        }
    }

    /// Pads the last byte with one bits and writes what is held.
    fn finish(mut self) {
        let pad = (8 - self.n % 8) % 8;
        self.put((1 << pad) - 1, pad);
        let bytes = self.n / 8;
        for k in (0..bytes).rev() {
            self.push((self.acc >> (8 * k)) as u8);
        }
    }
}

/// A coefficient's size category and its bits (Annex F: the low bits of
/// `v - 1` for negative values).
#[inline(always)]
fn category(v: i32) -> (u32, u32) {
    let size = 32 - v.unsigned_abs().leading_zeros();
    let bits = (if v < 0 { v - 1 } else { v }) as u32 & ((1u32 << size) - 1);
    (size, bits)
}

/// Codes one block: its DC as the difference from `prev`, then its AC
/// coefficients, visiting the non-zero ones only.
#[inline(always)]
fn code_block(bits: &mut Bits<'_>, zz: &[i32; 64], mask: u64, prev: i32, c: &Component) {
    let (size, value) = category(zz[0] - prev);
    let code = c.dc[size as usize];
    bits.put(
        (u32::from(code.bits) << size) | value,
        u32::from(code.len) + size,
    );
    let mut rest = mask & !1;
    let mut last = 0u32;
    while rest != 0 {
        let i = rest.trailing_zeros();
        rest &= rest - 1;
        let mut run = i - last - 1;
        while run > 15 {
            let zrl = c.ac[0xF0];
            bits.put(u32::from(zrl.bits), u32::from(zrl.len));
            run -= 16;
        }
        // Baseline AC values have at most 10 bits; rounding at the
        // finest quantizers can reach 1024.
        let (size, value) = category(zz[i as usize].clamp(-1023, 1023));
        let code = c.ac[((run << 4) | size) as usize];
        bits.put(
            (u32::from(code.bits) << size) | value,
            u32::from(code.len) + size,
        );
        last = i;
    }
    if last < 63 {
        let eob = c.ac[0x00];
        bits.put(u32::from(eob.bits), u32::from(eob.len));
    }
}

/// The scan: MCUs of 16 x 16 pixels (four luma blocks, one of each
/// chroma), a row of them at a time; the edges repeat the last pixel.
#[inline(always)]
fn scan_any(rgb: &[u8], w: usize, h: usize, tables: &Tables, out: &mut Vec<u8>) {
    let mcus = w.div_ceil(16);
    let pw = mcus * 16;
    // One MCU row: luma (level-shifted) 16 x pw, chroma 8 x pw / 2.
    let mut y = vec![0f32; 16 * pw];
    let mut cb = vec![0f32; 8 * pw / 2];
    let mut cr = vec![0f32; 8 * pw / 2];
    // A source row padded to whole MCUs, where the image is not.
    let mut padded = vec![0u8; 3 * pw];
    // Each 2 x 2 pixels' sums of red, green and blue: the chroma of their
    // mean (the conversion is linear).
    let (mut sr, mut sg, mut sb) = (vec![0f32; pw / 2], vec![0f32; pw / 2], vec![0f32; pw / 2]);
    let mut bits = Bits { out, acc: 0, n: 0 };
    let mut prev = [0i32; 3];
    for r0 in (0..h).step_by(16) {
        for r in 0..16 {
            let mut src = &rgb[3 * w * (r0 + r).min(h - 1)..][..3 * w];
            if w < pw {
                padded[..3 * w].copy_from_slice(src);
                for x in w..pw {
                    padded.copy_within(3 * (w - 1)..3 * w, 3 * x);
                }
                src = &padded;
            }
            let line = &mut y[r * pw..(r + 1) * pw];
            for (l, p) in line.iter_mut().zip(src.chunks_exact(3)) {
                let (red, green, blue) = (p[0] as f32, p[1] as f32, p[2] as f32);
                *l = 0.299 * red + 0.587 * green + 0.114 * blue - 128.0;
            }
            let first = r % 2 == 0;
            for (((p, sr), sg), sb) in src
                .chunks_exact(6)
                .zip(sr.iter_mut())
                .zip(sg.iter_mut())
                .zip(sb.iter_mut())
            {
                let pair = |c: usize| p[c] as f32 + p[c + 3] as f32;
                if first {
                    (*sr, *sg, *sb) = (pair(0), pair(1), pair(2));
                } else {
                    (*sr, *sg, *sb) = (*sr + pair(0), *sg + pair(1), *sb + pair(2));
                }
            }
            if !first {
                let half = pw / 2;
                let at = (r / 2) * half..(r / 2 + 1) * half;
                for ((((b, c), &red), &green), &blue) in cb[at.clone()]
                    .iter_mut()
                    .zip(cr[at].iter_mut())
                    .zip(&sr)
                    .zip(&sg)
                    .zip(&sb)
                {
                    let (red, green, blue) = (0.25 * red, 0.25 * green, 0.25 * blue);
                    *b = -0.168_736 * red - 0.331_264 * green + 0.5 * blue;
                    *c = 0.5 * red - 0.418_688 * green - 0.081_312 * blue;
                }
            }
        }
        let block = |plane: &[f32], stride: usize, x0: usize, r0: usize| -> [Lanes; 8] {
            std::array::from_fn(|r| {
                let line = &plane[(r0 + r) * stride + x0..][..8];
                lanes(|c| line[c])
            })
        };
        for m in 0..mcus {
            for (bx, by) in [(0, 0), (8, 0), (0, 8), (8, 8)] {
                let (zz, mask) = transform(block(&y, pw, 16 * m + bx, by), &tables.luma.recip);
                code_block(&mut bits, &zz, mask, prev[0], &tables.luma);
                prev[0] = zz[0];
            }
            for (k, plane) in [(1, &cb), (2, &cr)] {
                let (zz, mask) = transform(block(plane, pw / 2, 8 * m, 0), &tables.chroma.recip);
                code_block(&mut bits, &zz, mask, prev[k], &tables.chroma);
                prev[k] = zz[0];
            }
        }
    }
    bits.finish();
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth image (gradients and a soft disc, as ground and sky are)
    /// under a little noise, `w` x `h`.
    fn scene(w: usize, h: usize, seed: u32) -> Vec<u8> {
        let mut out = Vec::with_capacity(w * h * 3);
        for r in 0..h {
            for c in 0..w {
                let (x, y) = (c as f32 / w as f32, r as f32 / h as f32);
                let disc = (1.0 - ((x - 0.6).powi(2) + (y - 0.4).powi(2)) * 12.0).max(0.0);
                let k = (r * w + c) as u32;
                let noise = (crate::camera::splitmix64(u64::from(k ^ seed)) % 7) as f32 - 3.0;
                for (base, slope) in [(40.0, 150.0), (90.0, 80.0), (160.0, -60.0)] {
                    let v = base + slope * y + 60.0 * disc + noise;
                    out.push(v.clamp(0.0, 255.0) as u8);
                }
            }
        }
        out
    }

    fn decode(jpeg: &[u8]) -> (usize, usize, Vec<u8>) {
        let mut d = jpeg_decoder::Decoder::new(jpeg);
        let px = d.decode().expect("a JPEG the decoder reads");
        let info = d.info().expect("decoded");
        assert_eq!(info.pixel_format, jpeg_decoder::PixelFormat::RGB24);
        (info.width as usize, info.height as usize, px)
    }

    fn psnr(a: &[u8], b: &[u8]) -> f64 {
        let se: f64 = a
            .iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
            .sum();
        10.0 * (255.0f64.powi(2) / (se / a.len() as f64)).log10()
    }

    /// Another decoder reads what it writes back to the image: the size,
    /// and the pixels within the loss of quality 85, at sizes that are and
    /// are not whole MCUs (16 x 16), down to one pixel. (The tiny images
    /// hold the whole gradient in a few pixels, the hardest case for 4:2:0
    /// chroma; jpeg-encoder 0.7, which the cameras used before, gave 28.4,
    /// 35.7 and 42.1 dB at 7 x 5, 16 x 16 and 640 x 360, this encoder
    /// 30.6, 38.6 and 42.2.)
    #[test]
    fn another_decoder_reads_the_image_back() {
        for (w, h, least) in [
            (1, 1, 30.0),
            (7, 5, 30.0),
            (16, 16, 37.0),
            (33, 17, 38.0),
            (640, 360, 41.0),
            (250, 91, 40.0),
        ] {
            let rgb = scene(w, h, 3);
            let jpeg = encode(&rgb, w as u32, h as u32, 85).expect("encodes");
            let (dw, dh, px) = decode(&jpeg);
            assert_eq!((dw, dh), (w, h));
            let p = psnr(&px, &rgb);
            assert!(p > least, "{w} x {h}: {p:.1} dB");
        }
    }

    /// A flat colour is its blocks' DC alone: every pixel decodes to
    /// within a level or two of it.
    #[test]
    fn a_flat_colour_decodes_to_itself() {
        for colour in [[0u8, 0, 0], [255, 255, 255], [200, 120, 30], [12, 80, 240]] {
            let (w, h) = (40, 24);
            let rgb: Vec<u8> = (0..w * h).flat_map(|_| colour).collect();
            let (_, _, px) = decode(&encode(&rgb, w as u32, h as u32, 85).expect("encodes"));
            let worst = px.iter().zip(&rgb).map(|(&a, &b)| a.abs_diff(b)).max();
            assert!(worst <= Some(2), "{colour:?}: off by {worst:?}");
        }
    }

    /// Lower quality, smaller files and more loss; at 100, nearly lossless.
    #[test]
    fn quality_trades_size_for_fidelity() {
        let (w, h) = (320, 240);
        let rgb = scene(w, h, 9);
        let at = |q: u8| {
            let jpeg = encode(&rgb, w as u32, h as u32, q).expect("encodes");
            let (_, _, px) = decode(&jpeg);
            (jpeg.len(), psnr(&px, &rgb))
        };
        let (low, mid, high) = (at(30), at(85), at(100));
        assert!(low.0 < mid.0 && mid.0 < high.0, "{low:?} {mid:?} {high:?}");
        assert!(low.1 < mid.1 && mid.1 < high.1, "{low:?} {mid:?} {high:?}");
        assert!(high.1 > 40.0, "{high:?}");
    }

    /// The hardest content for the coder (full-scale grey noise and a
    /// one-pixel checkerboard: the largest coefficients, the longest
    /// codes, many 0xFF bytes to stuff) at the finest quantizers decodes
    /// to nearly the image: grey has no chroma to lose, and the luma's
    /// quantizers are all 1.
    #[test]
    fn noise_and_checkerboards_at_quality_100_decode_nearly_exactly() {
        let (w, h) = (64, 48);
        let noise: Vec<u8> = (0..w * h)
            .flat_map(|k| [crate::camera::splitmix64(k as u64) as u8; 3])
            .collect();
        let checker: Vec<u8> = (0..w * h)
            .flat_map(|k| [if (k % w + k / w) % 2 == 0 { 0u8 } else { 255 }; 3])
            .collect();
        for (name, rgb) in [("noise", noise), ("checkerboard", checker)] {
            let jpeg = encode(&rgb, w as u32, h as u32, 100).expect("encodes");
            assert!(
                jpeg.windows(2).any(|p| p == [0xFF, 0x00]),
                "{name}: no byte stuffed"
            );
            let (_, _, px) = decode(&jpeg);
            let p = psnr(&px, &rgb);
            assert!(p > 40.0, "{name}: {p:.1} dB");
        }
    }

    /// The baseline compilation writes the bytes the AVX2 one writes.
    #[test]
    fn the_avx2_scan_gives_the_baseline_bytes() {
        let (w, h) = (200, 70);
        let rgb = scene(w, h, 5);
        let tables = Tables::new(85);
        let mut baseline = Vec::new();
        scan_any(&rgb, w, h, &tables, &mut baseline);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let mut wide = Vec::new();
            // SAFETY: the processor has AVX2.
            unsafe { scan_avx2(&rgb, w, h, &tables, &mut wide) };
            assert!(wide == baseline);
        }
        let whole = encode(&rgb, w as u32, h as u32, 85).expect("encodes");
        assert!(whole.windows(baseline.len()).any(|s| s == baseline));
    }

    /// An image of no pixels, too large for the format, or with the wrong
    /// number of bytes is an error that says so.
    #[test]
    fn bad_images_are_errors_that_say_why() {
        let err = |rgb: &[u8], w: u32, h: u32| encode(rgb, w, h, 85).expect_err("refused");
        assert!(err(&[], 0, 4).contains("0 x 4"));
        assert!(err(&[0; 3], 70_000, 1).contains("65535"));
        assert!(err(&[0; 10], 2, 2).contains("10 bytes"));
    }
}

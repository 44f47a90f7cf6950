//! Image decoding to linear floating point, and writing PNG/EXR.
//!
//! 8- and 16-bit images are sRGB-decoded unless the capture says `encoding = "linear"`;
//! EXR is linear. Colour images are reduced to linear luminance (Rec. 709 weights) by
//! [`ImageF32::to_grey`], since shadows are a property of light, not colour.

use std::path::Path;

use super::config::Encoding;
use super::CaptureError;
use crate::io::{tmp_path, write_atomic};

/// A linear-light image, row-major, `channels` interleaved values per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 1 (grey) or 3 (RGB).
    pub channels: u32,
    /// `width * height * channels` values.
    pub data: Vec<f32>,
}

impl ImageF32 {
    /// A single-channel image filled with `value`.
    pub fn new_grey(width: u32, height: u32, value: f32) -> Self {
        Self { width, height, channels: 1, data: vec![value; (width * height) as usize] }
    }

    /// Value of channel `c` at pixel (x, y).
    #[inline]
    pub fn get(&self, x: u32, y: u32, c: u32) -> f32 {
        self.data[((y * self.width + x) * self.channels + c) as usize]
    }

    /// Linear luminance, one channel.
    pub fn to_grey(&self) -> ImageF32 {
        if self.channels == 1 {
            return self.clone();
        }
        let n = (self.width * self.height) as usize;
        let ch = self.channels as usize;
        let data = (0..n)
            .map(|i| {
                let p = &self.data[i * ch..i * ch + 3];
                0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]
            })
            .collect();
        ImageF32 { width: self.width, height: self.height, channels: 1, data }
    }
}

/// sRGB transfer curve, encoded [0, 1] -> linear [0, 1].
#[inline]
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear [0, 1] -> sRGB-encoded [0, 1].
#[inline]
pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

fn image_err(path: &Path, msg: impl std::fmt::Display) -> CaptureError {
    CaptureError::Image { path: path.to_path_buf(), msg: msg.to_string() }
}

fn is_exr(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("exr"))
}

/// Width and height from the file header, without decoding the pixels.
pub fn image_size(path: &Path) -> Result<(u32, u32), CaptureError> {
    if is_exr(path) {
        let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|e| image_err(path, e))?;
        let header = meta.headers.first().ok_or_else(|| image_err(path, "EXR file has no layer"))?;
        let s = header.layer_size;
        return Ok((s.width() as u32, s.height() as u32));
    }
    image::image_dimensions(path).map_err(|e| image_err(path, e))
}

/// Decodes an image to linear f32 (1 or 3 channels; alpha dropped).
pub fn load_linear(path: &Path, encoding: Encoding) -> Result<ImageF32, CaptureError> {
    if is_exr(path) {
        return load_exr(path);
    }
    let img = image::ImageReader::open(path)
        .map_err(|e| image_err(path, e))?
        .with_guessed_format()
        .map_err(|e| image_err(path, e))?
        .decode()
        .map_err(|e| image_err(path, e))?;
    let (width, height) = (img.width(), img.height());
    let grey = matches!(img.color().channel_count(), 1 | 2);
    let sixteen = img.color().bytes_per_pixel() / img.color().channel_count() >= 2;
    let channels = if grey { 1 } else { 3 };
    let decode: Box<dyn Fn(f32) -> f32> = match encoding {
        Encoding::Srgb => Box::new(srgb_to_linear),
        Encoding::Linear => Box::new(|v| v),
    };
    let data: Vec<f32> = if sixteen {
        let lut: Vec<f32> = (0..=u16::MAX).map(|v| decode(v as f32 / 65535.0)).collect();
        if grey {
            img.to_luma16().into_raw().into_iter().map(|v| lut[v as usize]).collect()
        } else {
            img.to_rgb16().into_raw().into_iter().map(|v| lut[v as usize]).collect()
        }
    } else {
        let lut: Vec<f32> = (0..=u8::MAX).map(|v| decode(v as f32 / 255.0)).collect();
        if grey {
            img.to_luma8().into_raw().into_iter().map(|v| lut[v as usize]).collect()
        } else {
            img.to_rgb8().into_raw().into_iter().map(|v| lut[v as usize]).collect()
        }
    };
    Ok(ImageF32 { width, height, channels, data })
}

/// Largest EXR layer read (samples over all channels): 128 M samples is 512 MB of f32, far
/// beyond any rig photo; a corrupt header claiming more would otherwise be allocated as is.
const MAX_EXR_SAMPLES: usize = 1 << 27;

/// Refuses EXR headers whose sizes a decoder would allocate blindly (fuzzing found a
/// 9 GB allocation, then an abort, from a 439-byte file).
fn check_exr_header(path: &Path) -> Result<(), CaptureError> {
    let file_len = std::fs::metadata(path).map_err(|e| image_err(path, e))?.len();
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|e| image_err(path, e))?;
    for h in meta.headers.iter() {
        let s = h.layer_size;
        let n = s.width().saturating_mul(s.height()).saturating_mul(h.channels.list.len().max(1));
        if n > MAX_EXR_SAMPLES {
            return Err(image_err(
                path,
                format!(
                    "EXR layer of {} x {} x {} samples is too large",
                    s.width(),
                    s.height(),
                    h.channels.list.len()
                ),
            ));
        }
        // Every chunk has an 8-byte entry in the offset table, so a real file is at least that long.
        if (h.chunk_count as u64).saturating_mul(8) > file_len {
            return Err(image_err(
                path,
                format!("EXR header claims {} chunks in a {file_len}-byte file", h.chunk_count),
            ));
        }
    }
    Ok(())
}

/// Reads the first layer of an EXR: `Y`, `Z` or one channel as grey; `R G B` as colour.
pub fn load_exr(path: &Path) -> Result<ImageF32, CaptureError> {
    use exr::prelude::*;
    check_exr_header(path)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| image_err(path, e))?;
    let layer = image.layer_data;
    let size = layer.size;
    let (w, h) = (size.width(), size.height());
    let chans = &layer.channel_data.list;
    let find = |name: &str| chans.iter().find(|c| c.name.to_string() == name);
    let to_vec = |c: &AnyChannel<FlatSamples>| -> Vec<f32> {
        match &c.sample_data {
            FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
            FlatSamples::F32(v) => v.clone(),
            FlatSamples::U32(v) => v.iter().map(|&x| x as f32).collect(),
        }
    };
    let (channels, data) = if let (Some(r), Some(g), Some(b)) = (find("R"), find("G"), find("B")) {
        let (r, g, b) = (to_vec(r), to_vec(g), to_vec(b));
        let mut data = Vec::with_capacity(w * h * 3);
        for i in 0..w * h {
            data.extend_from_slice(&[r[i], g[i], b[i]]);
        }
        (3, data)
    } else {
        let c = find("Y")
            .or_else(|| find("Z"))
            .or_else(|| chans.first())
            .ok_or_else(|| image_err(path, "EXR layer has no channels"))?;
        (1, to_vec(c))
    };
    if data.len() != w * h * channels {
        return Err(image_err(path, "EXR channel has the wrong number of samples"));
    }
    Ok(ImageF32 { width: w as u32, height: h as u32, channels: channels as u32, data })
}

/// Encodes a PNG in memory: 8-bit grey or RGB (`channels` 1 or 3) or 16-bit grey/RGB.
pub fn encode_png(
    width: u32,
    height: u32,
    channels: u32,
    data: PngData<'_>,
) -> Result<Vec<u8>, image::ImageError> {
    encode_png_with(width, height, channels, data, false)
}

/// [`encode_png`] with the smallest files (`best`: several times slower; used for the
/// recorded fixtures, whose bytes are checked) or fast compression (every picture a run
/// writes: on rig-chair, best compression made `umbra calibrate` spend 20 of its 24 s on its
/// 17 diagnostic pictures).
pub fn encode_png_with(
    width: u32,
    height: u32,
    channels: u32,
    data: PngData<'_>,
    best: bool,
) -> Result<Vec<u8>, image::ImageError> {
    use image::codecs::png::CompressionType;
    use image::{ExtendedColorType, ImageEncoder};
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        if best { CompressionType::Best } else { CompressionType::Fast },
        image::codecs::png::FilterType::Adaptive,
    );
    match data {
        PngData::U8(d) => {
            let ct = if channels == 1 { ExtendedColorType::L8 } else { ExtendedColorType::Rgb8 };
            enc.write_image(d, width, height, ct)?;
        }
        PngData::U16(d) => {
            let ct = if channels == 1 { ExtendedColorType::L16 } else { ExtendedColorType::Rgb16 };
            let bytes: Vec<u8> = d.iter().flat_map(|v| v.to_ne_bytes()).collect();
            enc.write_image(&bytes, width, height, ct)?;
        }
    }
    Ok(out)
}

/// Pixel data for [`encode_png`].
pub enum PngData<'a> {
    /// 8 bits per sample.
    U8(&'a [u8]),
    /// 16 bits per sample.
    U16(&'a [u16]),
}

/// Writes an 8-bit PNG atomically.
pub fn write_png8(path: &Path, width: u32, height: u32, channels: u32, data: &[u8]) -> std::io::Result<()> {
    let bytes = encode_png(width, height, channels, PngData::U8(data)).map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

/// Writes a 16-bit PNG atomically.
pub fn write_png16(path: &Path, width: u32, height: u32, channels: u32, data: &[u16]) -> std::io::Result<()> {
    let bytes = encode_png(width, height, channels, PngData::U16(data)).map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

/// [`write_png8`] with the best compression (recorded captures: small, byte-stable files).
pub fn write_png8_best(
    path: &Path,
    width: u32,
    height: u32,
    channels: u32,
    data: &[u8],
) -> std::io::Result<()> {
    let bytes =
        encode_png_with(width, height, channels, PngData::U8(data), true).map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

/// [`write_png16`] with the best compression.
pub fn write_png16_best(
    path: &Path,
    width: u32,
    height: u32,
    channels: u32,
    data: &[u16],
) -> std::io::Result<()> {
    let bytes =
        encode_png_with(width, height, channels, PngData::U16(data), true).map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

/// Writes float32 channels (`names`, each `width * height` values) to an EXR atomically.
pub fn write_exr(
    path: &Path,
    width: u32,
    height: u32,
    names: &[&str],
    channels: &[&[f32]],
) -> std::io::Result<()> {
    use exr::prelude::*;
    let (w, h) = (width as usize, height as usize);
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> =
        names.iter().zip(channels).map(|(n, c)| AnyChannel::new(*n, FlatSamples::F32(c.to_vec()))).collect();
    let layer =
        Layer::new((w, h), LayerAttributes::default(), Encoding::SMALL_LOSSLESS, AnyChannels::sort(list));
    let img = Image::from_layer(layer);
    let tmp = tmp_path(path);
    img.write().to_file(&tmp).map_err(std::io::Error::other)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 16-bit PNGs must read back as written: the encoder takes native-endian samples, and
    /// big-endian ones (as an earlier version passed) came back byte-swapped, so boards
    /// rendered with `umbra synth --bits 16` were never detected.
    #[test]
    fn png16_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let values: Vec<u16> = vec![0, 1, 255, 256, 4097, 32768, 65534, 65535];
        for (name, best) in [("fast.png", false), ("best.png", true)] {
            let path = dir.path().join(name);
            if best {
                write_png16_best(&path, 4, 2, 1, &values).unwrap();
            } else {
                write_png16(&path, 4, 2, 1, &values).unwrap();
            }
            let img = image::open(&path).unwrap().into_luma16();
            assert_eq!(img.into_raw(), values, "{name}");
            let lin = load_linear(&path, Encoding::Linear).unwrap();
            for (l, v) in lin.data.iter().zip(&values) {
                assert!((l - *v as f32 / 65535.0).abs() < 1e-6, "{name}: {l} for {v}");
            }
        }
    }
}

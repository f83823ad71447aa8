//! No input panics the MJPEG frame decoder, its chroma subsampling reader or its chroma
//! quantization table reader; a frame that decodes has a chroma grid of its size when it has
//! one, and the tables its header names.
#![no_main]
use adis_vision::frame::{
    jpeg_chroma_quant_tables, jpeg_chroma_subsampling, mjpeg_to_frame_with_chroma_grid,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let sub = jpeg_chroma_subsampling(data);
    let tables = jpeg_chroma_quant_tables(data);
    if let Some(t) = &tables {
        assert!(t.iter().flatten().all(|&q| q > 0));
    }
    if let Ok(f) = mjpeg_to_frame_with_chroma_grid(data) {
        assert!(f.jpeg_chroma_quant().is_none() || f.jpeg_chroma_quant() == tables.as_ref());
        if let Some(g) = f.chroma_grid() {
            assert!(sub.is_some());
            let (sx, sy) = (u32::from(g.sub_x_px()), u32::from(g.sub_y_px()));
            assert_eq!(g.samples().width_px(), f.width_px().div_ceil(sx));
            assert_eq!(g.samples().height_px(), f.height_px().div_ceil(sy));
        }
    }
});

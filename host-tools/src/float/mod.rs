//! The float model: the U-Net in candle built from the kernel's spec, its
//! training, the head margin and the ONNX export. Depends on
//! [`crate::data`] and [`crate::eval`].

pub mod im2col;
pub mod margin;
pub mod model;
pub mod onnx;
pub mod train;

//! im2col and its adjoint col2im as candle custom ops.
//!
//! Why not candle's own ops: building the columns from `pad` + nine `narrow`s +
//! `stack` is exact, but its backward pass pads and adds a full-size zero
//! tensor per tap. Measured on this machine, that bookkeeping (allocation,
//! page faults, element-wise adds) took about 85 % of a training step and the
//! matmul only 12 %. These two loops do the same work once, split over the
//! batch and channels with rayon.
//!
//! Layout: for an input `[B, C, H, W]`, the columns are `[B, C·k·k, H·W]`,
//! row `c·k·k + ky·k + kx`, column `y·W + x`, holding
//! `x[b, c, y + (ky − k/2)·d, x + (kx − k/2)·d]` or 0 outside the image
//! ("same" zero padding, stride 1, dilation `d`).

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Geometry of one "same" convolution's columns.
#[derive(Clone, Copy, Debug)]
pub struct Im2Col {
    /// Kernel size (odd).
    pub kernel: usize,
    /// Dilation (≥ 1).
    pub dilation: usize,
}

/// The adjoint of [`Im2Col`]: sums every column entry back into the pixel it
/// was copied from. Used as its backward pass.
#[derive(Clone, Copy, Debug)]
struct Col2Im {
    geometry: Im2Col,
    channels: usize,
    height: usize,
    width: usize,
}

impl Im2Col {
    /// The input offset of tap `t` along one axis, in pixels.
    fn offset(&self, t: usize) -> isize {
        (t as isize - (self.kernel / 2) as isize) * self.dilation as isize
    }

    /// Visits, for one channel plane `h × w`, every (tap, output pixel, input
    /// pixel) triple that lies inside the image: `f(column_index, input_index)`,
    /// with `column_index` relative to this channel's `k·k·h·w` block.
    fn for_each_tap(&self, h: usize, w: usize, mut f: impl FnMut(usize, usize)) {
        let k = self.kernel;
        for ky in 0..k {
            let dy = self.offset(ky);
            for kx in 0..k {
                let dx = self.offset(kx);
                let row = (ky * k + kx) * h * w;
                // Output x range whose input x + dx lies in 0..w.
                let x0 = (-dx).max(0) as usize;
                let x1 = (w as isize - dx).clamp(0, w as isize) as usize;
                for y in 0..h {
                    let iy = y as isize + dy;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    for x in x0..x1 {
                        f(row + y * w + x, iy as usize * w + (x as isize + dx) as usize);
                    }
                }
            }
        }
    }
}

/// The contiguous f32 data of a storage, or an error naming the op.
fn f32_slice<'a>(op: &str, storage: &'a CpuStorage, layout: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op}: only f32 is supported");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op}: the input must be contiguous");
    };
    Ok(&data[start..end])
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = layout.shape().dims4()?;
        let input = f32_slice(self.name(), storage, layout)?;
        let kk = self.kernel * self.kernel;
        let mut cols = vec![0f32; b * c * kk * h * w];
        cols.par_chunks_mut(kk * h * w)
            .zip(input.par_chunks(h * w))
            .for_each(|(block, plane)| self.for_each_tap(h, w, |ci, ii| block[ci] = plane[ii]));
        Ok((CpuStorage::F32(cols), Shape::from((b, c * kk, h * w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (_, channels, height, width) = arg.dims4()?;
        let op = Col2Im {
            geometry: *self,
            channels,
            height,
            width,
        };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&op)?))
    }
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, rows, pixels) = layout.shape().dims3()?;
        let (c, h, w) = (self.channels, self.height, self.width);
        let kk = self.geometry.kernel * self.geometry.kernel;
        if rows != c * kk || pixels != h * w {
            candle_core::bail!("col2im: columns [{b}, {rows}, {pixels}] do not fit [{c}, {h}, {w}]");
        }
        let cols = f32_slice(self.name(), storage, layout)?;
        let mut grad = vec![0f32; b * c * h * w];
        grad.par_chunks_mut(h * w)
            .zip(cols.par_chunks(kk * h * w))
            .for_each(|(plane, block)| self.geometry.for_each_tap(h, w, |ci, ii| plane[ii] += block[ci]));
        Ok((CpuStorage::F32(grad), Shape::from((b, c, h, w))))
    }
}

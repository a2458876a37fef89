//! The MPPI loop: nominal init, iterations over blocks on the current rayon pool, fixed-order merge,
//! best-over-all-iterations, float64 re-evaluation.

use crate::eval::{evaluate, integrate_100hz, integrate_poses, nominal_controls};
use crate::kernel::{BLOCK_SAMPLES, BlockResult, BlockScratch, Ctx, run_block};
use crate::rng::iteration_key;
use crate::simd::Portable;
use crate::{EsdfView, MppiError, MppiParams, NoiseKey, Plan};
use rayon::prelude::*;
use std::sync::Mutex;

/// Which kernel backend to use. All give the same bits; `Auto` picks the fastest the CPU supports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backend {
    /// AVX-512 if available, else AVX2 + FMA, else portable.
    Auto,
    /// Plain Rust, no `std::arch` (the reference for the bit-identity tests).
    Portable,
    /// AVX2 + FMA if available, else portable.
    Avx2,
    /// AVX-512F/DQ if available, else AVX2 + FMA, else portable.
    Avx512,
}

#[derive(Clone, Copy, Debug)]
enum Kernel {
    Portable(Portable),
    #[cfg(target_arch = "x86_64")]
    Avx2(crate::simd::Avx2),
    #[cfg(target_arch = "x86_64")]
    Avx512(crate::simd::Avx512),
}

impl Kernel {
    fn resolve(b: Backend) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            use crate::simd::{Avx2, Avx512};
            if matches!(b, Backend::Auto | Backend::Avx512)
                && let Some(t) = Avx512::detect()
            {
                return Kernel::Avx512(t);
            }
            if matches!(b, Backend::Auto | Backend::Avx512 | Backend::Avx2)
                && let Some(t) = Avx2::detect()
            {
                return Kernel::Avx2(t);
            }
        }
        let _ = b;
        Kernel::Portable(Portable)
    }

    fn backend(self) -> Backend {
        match self {
            Kernel::Portable(_) => Backend::Portable,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2(_) => Backend::Avx2,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512(_) => Backend::Avx512,
        }
    }

    #[inline]
    fn run(self, ctx: &Ctx<'_>, block: usize, sc: &mut BlockScratch, out: &mut BlockResult) {
        match self {
            Kernel::Portable(p) => run_block(p, ctx, block, sc, out),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2(t) => t.run_block(ctx, block, sc, out),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512(t) => t.run_block(ctx, block, sc, out),
        }
    }
}

/// `e^x` in float64 for the block merge (own polynomial, so the merge is the same on every platform):
/// Cody–Waite reduction by ln 2 and a degree-13 Taylor polynomial, relative error < 4e-16; 0 below −708.
const INV_FACT: [f64; 14] = {
    let mut t = [1.0f64; 14];
    let mut f = 1.0f64;
    let mut k = 1;
    while k < 14 {
        f *= k as f64;
        t[k] = 1.0 / f;
        k += 1;
    }
    t
};

#[allow(clippy::excessive_precision)] // fdlibm's ln 2 split, quoted as published
fn exp64(x: f64) -> f64 {
    if x.is_nan() || x < -708.0 {
        return 0.0;
    }
    if x > 709.0 {
        return f64::INFINITY;
    }
    const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
    let n = (x * std::f64::consts::LOG2_E).round_ties_even();
    // n·LN2_HI is exact (LN2_HI has 32 significant bits, |n| < 1100).
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Horner over 1/k!, k = 13 down to 1.
    let mut p: f64 = INV_FACT[13];
    for k in (1..13).rev() {
        p = p * r + INV_FACT[k];
    }
    let y = p * r + 1.0;
    let ni = n as i64;
    // 2^n for n in [-1022, 1023]; n = -1023 only for x < -708.4, excluded above.
    y * f64::from_bits(((ni + 1023) as u64) << 52)
}

/// Copy `esdf` into `out` with a one-cell border that repeats the nearest edge cell: bilinear
/// interpolation on the padded grid at a point of the closed domain equals the reference's (coordinates
/// clamped to the outermost cell centres), with no clamping in the hot loop.
fn pad_grid(esdf: &EsdfView<'_>, out: &mut Vec<f32>) {
    let (nx, ny) = (esdf.nx, esdf.ny);
    out.clear();
    out.reserve((nx + 2) * (ny + 2));
    for i in 0..nx + 2 {
        let row = &esdf.data[(i.clamp(1, nx) - 1) * ny..][..ny];
        out.push(row[0]);
        out.extend_from_slice(row);
        out.push(row[ny - 1]);
    }
}

/// An MPPI planner with its scratch (allocated on the first plan, reused after).
pub struct Planner {
    params: MppiParams,
    kernel: Kernel,
    blocks: Vec<BlockResult>,
    /// One scratch per worker thread of the pool, indexed by `rayon::current_thread_index`.
    scratch: Vec<Mutex<BlockScratch>>,
    nominal_v: Vec<f32>,
    nominal_w: Vec<f32>,
    acc_v: Vec<f64>,
    acc_w: Vec<f64>,
    best_v: Vec<f32>,
    best_w: Vec<f32>,
    /// The ESDF with a one-cell border replicating its edges, `(nx + 2) × (ny + 2)`, x-index-major.
    padded: Vec<f32>,
    /// Its bilinear coefficients (`simd::bilinear_grid`).
    coef: Vec<[f32; 4]>,
}

impl Planner {
    /// A planner with the fastest backend the CPU supports. Parameters are checked by `plan`.
    pub fn new(params: MppiParams) -> Planner {
        Planner::with_backend(params, Backend::Auto)
    }

    /// A planner with a chosen backend (falling back to the next one the CPU supports).
    pub fn with_backend(params: MppiParams, backend: Backend) -> Planner {
        Planner {
            params,
            kernel: Kernel::resolve(backend),
            blocks: Vec::new(),
            scratch: Vec::new(),
            nominal_v: Vec::new(),
            nominal_w: Vec::new(),
            acc_v: Vec::new(),
            acc_w: Vec::new(),
            best_v: Vec::new(),
            best_w: Vec::new(),
            padded: Vec::new(),
            coef: Vec::new(),
        }
    }

    pub fn params(&self) -> &MppiParams {
        &self.params
    }

    /// The nominal sequence `(v, ω)` after the last softmin update of the most recent `plan` (what a
    /// further iteration would sample around); empty before the first plan.
    pub fn nominal(&self) -> Vec<[f32; 2]> {
        self.nominal_v
            .iter()
            .zip(&self.nominal_w)
            .map(|(&v, &w)| [v, w])
            .collect()
    }

    /// The backend actually in use.
    pub fn backend(&self) -> Backend {
        self.kernel.backend()
    }

    /// Plan to `goal` (robot frame, from (0, 0, 0)) over `esdf`. An unreachable goal, a goal inside an
    /// obstacle or outside the grid gives the best partial trajectory with `reached == false`; errors are
    /// only for invalid parameters, an inconsistent ESDF view or a non-finite goal.
    pub fn plan(
        &mut self,
        esdf: &EsdfView<'_>,
        goal: [f32; 2],
        key: NoiseKey,
    ) -> Result<Plan, MppiError> {
        self.params.validate()?;
        esdf.validate()?;
        if !(goal[0].is_finite() && goal[1].is_finite()) {
            return Err(MppiError::NonFiniteGoal(goal[0], goal[1]));
        }
        let p = self.params.clone();
        let h = p.horizon_steps;
        let n_blocks = p.samples.div_ceil(BLOCK_SAMPLES);
        let threads = rayon::current_num_threads().max(1);
        self.prepare(h, n_blocks, threads);

        let f = |x: f64| x as f32;
        pad_grid(esdf, &mut self.padded);
        crate::simd::bilinear_grid(&self.padded, esdf.ny + 2, &mut self.coef);
        let nominal = nominal_controls(goal, &p);
        for (t, u) in nominal.iter().enumerate() {
            self.nominal_v[t] = u[0];
            self.nominal_w[t] = u[1];
        }

        let Some(grid) = crate::simd::GatherGrid::new(&self.coef) else {
            return Err(MppiError::InvalidEsdf(format!(
                "grid {}×{} is empty or too large",
                esdf.nx, esdf.ny
            )));
        };
        let mut best_cost = f32::INFINITY;
        let mut best_iteration = 0u32;
        let mut best_sample = 0u32;
        let inv_lambda = 1.0 / p.lambda;
        for it in 0..p.iterations {
            let ctx = Ctx {
                grid,
                nx: esdf.nx as i32,
                ny: esdf.ny as i32,
                stride: esdf.ny as i32 + 2,
                small_grid: self.padded.len() <= 1 << 24,
                x0: esdf.origin_x,
                y0: esdf.origin_y,
                inv_res: 1.0 / esdf.resolution,
                gx: goal[0],
                gy: goal[1],
                nominal_v: &self.nominal_v,
                nominal_w: &self.nominal_w,
                horizon: h,
                samples: p.samples,
                dt: f(p.dt),
                v_min: f(p.v_min),
                v_max: f(p.v_max),
                w_min: f(p.w_min),
                w_max: f(p.w_max),
                std_v: f(p.noise_std_v),
                std_w: f(p.noise_std_w),
                radius: f(p.robot_radius),
                margin: f(p.safety_margin),
                c_term: f(p.w_terminal),
                c_min: f(p.w_min_dist),
                c_run: f(p.w_mean_dist / h as f64),
                c_clear: f(p.w_clearance / h as f64),
                c_coll: f(p.w_collision),
                c_ctrl: f(p.w_control / h as f64),
                c_smooth: f(p.w_smooth / (h - 1) as f64),
                inv_lambda: f(inv_lambda),
                small_turn: f(p.w_min).abs().max(f(p.w_max).abs()) * f(p.dt) <= 0.78,
                tiny_turn: f(p.w_min).abs().max(f(p.w_max).abs()) * f(p.dt) <= 0.25,
                key: iteration_key(key, it as u32),
            };
            let kernel = self.kernel;
            // One task per block (balanced to the last block by work stealing), each worker reusing
            // its own scratch: which worker runs a block never changes its result.
            let scratch = &self.scratch;
            self.blocks
                .par_iter_mut()
                .enumerate()
                .for_each(|(bi, out)| {
                    let ti = rayon::current_thread_index().unwrap_or(0) % scratch.len();
                    let mut sc = scratch[ti].lock().unwrap_or_else(|e| e.into_inner());
                    kernel.run(&ctx, bi, &mut sc, out);
                });

            // Merge in block order.
            let mut m = f32::INFINITY;
            for b in &self.blocks {
                if b.min_cost < m {
                    m = b.min_cost;
                }
            }
            for b in &self.blocks {
                if b.min_cost < best_cost {
                    best_cost = b.min_cost;
                    best_iteration = it as u32;
                    best_sample = b.best_sample as u32;
                    self.best_v.copy_from_slice(&b.best_v);
                    self.best_w.copy_from_slice(&b.best_om);
                }
            }
            if !m.is_finite() {
                continue;
            }
            self.acc_v.fill(0.0);
            self.acc_w.fill(0.0);
            let mut total = 0.0f64;
            for b in &self.blocks {
                if !b.min_cost.is_finite() {
                    continue;
                }
                let e = exp64(-((b.min_cost as f64) - (m as f64)) * inv_lambda);
                total += e * b.sum_w;
                for t in 0..h {
                    self.acc_v[t] += e * b.sum_v[t];
                    self.acc_w[t] += e * b.sum_om[t];
                }
            }
            if total > 0.0 && total.is_finite() {
                for t in 0..h {
                    self.nominal_v[t] = (self.acc_v[t] / total) as f32;
                    self.nominal_w[t] = (self.acc_w[t] / total) as f32;
                }
            }
        }

        let controls: Vec<[f32; 2]> = if best_cost.is_finite() {
            self.best_v
                .iter()
                .zip(&self.best_w)
                .map(|(&v, &w)| [v, w])
                .collect()
        } else {
            // Unreachable with finite inputs (every sample has a finite cost); keep a defined output.
            nominal
                .iter()
                .map(|u| {
                    [
                        u[0].clamp(f(p.v_min), f(p.v_max)),
                        u[1].clamp(f(p.w_min), f(p.w_max)),
                    ]
                })
                .collect()
        };
        let ev = evaluate(esdf, &controls, goal, &p);
        Ok(Plan {
            poses: integrate_poses(&controls, p.dt),
            path_100hz: integrate_100hz(&controls, p.dt, p.supervision_substeps),
            controls,
            cost: ev.cost,
            reached: ev.reached,
            collision_free: ev.collision_free,
            min_clearance: ev.min_clearance as f32,
            final_dist: ev.final_dist as f32,
            closest_dist: ev.closest_dist as f32,
            sampled_cost: best_cost,
            best_iteration,
            best_sample,
        })
    }

    /// Size the scratch (allocates only when a size changed since the last plan).
    fn prepare(&mut self, h: usize, n_blocks: usize, threads: usize) {
        if self.blocks.len() != n_blocks || self.blocks.first().is_some_and(|b| b.sum_v.len() != h)
        {
            self.blocks = (0..n_blocks).map(|_| BlockResult::new(h)).collect();
        }
        if self
            .scratch
            .first_mut()
            .is_some_and(|s| s.get_mut().map_or(true, |s| s.horizon() != h))
        {
            self.scratch.clear();
        }
        while self.scratch.len() < threads {
            self.scratch.push(Mutex::new(BlockScratch::new(h)));
        }
        for v in [
            &mut self.nominal_v,
            &mut self.nominal_w,
            &mut self.best_v,
            &mut self.best_w,
        ] {
            v.resize(h, 0.0);
        }
        for v in [&mut self.acc_v, &mut self.acc_w] {
            v.resize(h, 0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::exp64;

    #[test]
    fn exp64_accuracy() {
        for i in 0..=20_000 {
            let x = -700.0 * i as f64 / 20_000.0;
            let rel = ((exp64(x) - x.exp()) / x.exp()).abs();
            assert!(rel < 4e-16, "exp64({x}) rel {rel}");
        }
        assert_eq!(exp64(0.0), 1.0);
        assert_eq!(exp64(f64::NEG_INFINITY), 0.0);
    }
}

// Fused multi-resolution hash-grid encoding on the CPU: one pass over the points per level for
// the forward (corner rows, trilinear weights, gather), and one for the backward (scatter-add of
// w_c · g into the table, and ∂/∂x from the corner differences). Registered as the operators
// ddnerf_hashgrid::encode and ddnerf_hashgrid::encode_backward through torch.library; the
// autograd rule and the build at run time live in hashgrid_kernel.py. The library also carries
// ddnerf_hashgrid::flush_denormal_in_pool, torch's flush-denormal flag for its OpenMP threads.
//
// Conventions, identical to the reference in hashgrid.py:
//   pos = x · N_l, c = min(⌊pos⌋, N_l − 1), f = pos − c;
//   corner k = 4 c_z + 2 c_y + c_x has row  c_x + (N_l + 1)(c_y + (N_l + 1) c_z)  when dense,
//   else (c_x · 1 ⊕ c_y · 2654435761 ⊕ c_z · 805459861) mod T_l, with T_l = 2^k, which uint32
//   arithmetic computes exactly (the mod 2^32 of the products does not change the low k bits);
//   y_l = Σ_c w_c θ_l[row_c], w_c = Π_d (f_d if c_d = 1 else 1 − f_d).

#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <cstdint>
#include <vector>

#if defined(__SSE__) || defined(__x86_64__)
#include <xmmintrin.h>
#endif

namespace {

struct Level {
  int64_t res;     // N_l
  int64_t offset;  // first row of the level in the table
  int64_t size;    // T_l
  bool dense;      // (N_l + 1)^3 <= T_l: one row per lattice point
};

std::vector<Level> levels_of(at::IntArrayRef res, at::IntArrayRef offsets, at::IntArrayRef sizes,
                             at::IntArrayRef dense) {
  TORCH_CHECK(res.size() == offsets.size() && res.size() == sizes.size() &&
                  res.size() == dense.size(),
              "hash-grid levels: resolutions, offsets, sizes and dense differ in length");
  std::vector<Level> out;
  for (size_t l = 0; l < res.size(); ++l) {
    TORCH_CHECK(dense[l] || (sizes[l] & (sizes[l] - 1)) == 0,
                "a hashed level needs a power-of-two table, got ", sizes[l]);
    out.push_back({res[l], offsets[l], sizes[l], dense[l] != 0});
  }
  return out;
}

// The cell of one point at one level: the 8 corner rows (absolute, in the whole table) and the
// fractional position f.
template <typename scalar_t>
struct Cell {
  int64_t rows[8];
  scalar_t f[3];

  inline void locate(const scalar_t* x, const Level& lv) {
    int64_t c[3];
    for (int d = 0; d < 3; ++d) {
      // x ∈ [0, 1] (the caller clamps), so truncation is the floor; the clamp to
      // [0, N_l − 1] also keeps any other input (NaN included) inside the table.
      const scalar_t pos = x[d] * static_cast<scalar_t>(lv.res);
      int64_t low = static_cast<int64_t>(pos);
      low = low < 0 ? 0 : (low > lv.res - 1 ? lv.res - 1 : low);
      c[d] = low;
      f[d] = pos - static_cast<scalar_t>(low);
    }
    if (lv.dense) {
      const int64_t side = lv.res + 1;
      for (int k = 0; k < 8; ++k) {
        const int64_t cx = c[0] + (k & 1), cy = c[1] + ((k >> 1) & 1), cz = c[2] + (k >> 2);
        rows[k] = lv.offset + cx + side * (cy + side * cz);
      }
    } else {
      const uint32_t mask = static_cast<uint32_t>(lv.size - 1);
      const uint32_t hx[2] = {static_cast<uint32_t>(c[0]), static_cast<uint32_t>(c[0] + 1)};
      const uint32_t hy[2] = {static_cast<uint32_t>(c[1]) * 2654435761u,
                              static_cast<uint32_t>(c[1] + 1) * 2654435761u};
      const uint32_t hz[2] = {static_cast<uint32_t>(c[2]) * 805459861u,
                              static_cast<uint32_t>(c[2] + 1) * 805459861u};
      for (int k = 0; k < 8; ++k) {
        rows[k] = lv.offset + ((hx[k & 1] ^ hy[(k >> 1) & 1] ^ hz[k >> 2]) & mask);
      }
    }
  }

  // w_c for the 8 corners.
  inline void weights(scalar_t* w) const {
    for (int k = 0; k < 8; ++k) {
      const scalar_t wx = (k & 1) ? f[0] : 1 - f[0];
      const scalar_t wy = ((k >> 1) & 1) ? f[1] : 1 - f[1];
      const scalar_t wz = (k >> 2) ? f[2] : 1 - f[2];
      w[k] = wx * wy * wz;
    }
  }
};

// FC > 0: the feature width known at compile time; FC == 0: `feat` at run time.
template <typename scalar_t, int FC>
void forward_kernel(const scalar_t* x, const scalar_t* table, scalar_t* out, int64_t n,
                    int64_t feat, const std::vector<Level>& levels) {
  const int64_t F = FC > 0 ? FC : feat;
  const int64_t L = static_cast<int64_t>(levels.size());
  // Chunks of points; inside a chunk the level loop is outermost so that one level's table
  // stays in cache while its points are gathered.
  at::parallel_for(0, n, 2048, [&](int64_t begin, int64_t end) {
    Cell<scalar_t> cell;
    scalar_t w[8];
    for (int64_t l = 0; l < L; ++l) {
      const Level& lv = levels[l];
      for (int64_t i = begin; i < end; ++i) {
        cell.locate(x + 3 * i, lv);
        cell.weights(w);
        scalar_t* o = out + i * L * F + l * F;
        for (int64_t j = 0; j < F; ++j) o[j] = 0;
        for (int k = 0; k < 8; ++k) {
          const scalar_t* e = table + cell.rows[k] * F;
          for (int64_t j = 0; j < F; ++j) o[j] += w[k] * e[j];
        }
      }
    }
  });
}

// Levels own disjoint rows of the table, so the scatter-add runs in parallel over levels
// without atomics. ∂/∂x of level l goes to its own slice dx[l] (summed over levels after).
template <typename scalar_t, int FC>
void backward_kernel(const scalar_t* grad, const scalar_t* x, const scalar_t* table,
                     scalar_t* dtable, scalar_t* dx, int64_t n, int64_t feat,
                     const std::vector<Level>& levels) {
  const int64_t F = FC > 0 ? FC : feat;
  const int64_t L = static_cast<int64_t>(levels.size());
  at::parallel_for(0, L, 1, [&](int64_t lbegin, int64_t lend) {
    Cell<scalar_t> cell;
    scalar_t w[8];
    for (int64_t l = lbegin; l < lend; ++l) {
      const Level& lv = levels[l];
      const scalar_t res = static_cast<scalar_t>(lv.res);
      scalar_t* dx_l = dx ? dx + l * n * 3 : nullptr;
      for (int64_t i = 0; i < n; ++i) {
        const scalar_t* g = grad + i * L * F + l * F;
        cell.locate(x + 3 * i, lv);
        if (dtable) {
          cell.weights(w);
          for (int k = 0; k < 8; ++k) {
            scalar_t* d = dtable + cell.rows[k] * F;
            for (int64_t j = 0; j < F; ++j) d[j] += w[k] * g[j];
          }
        }
        if (dx_l) {
          // s_c = g · e_c; ∂y/∂f_d = Σ_c ±(product of the other two weights) s_c.
          const scalar_t* f = cell.f;
          scalar_t dfx = 0, dfy = 0, dfz = 0;
          for (int k = 0; k < 8; ++k) {
            const scalar_t* e = table + cell.rows[k] * F;
            scalar_t s = 0;
            for (int64_t j = 0; j < F; ++j) s += g[j] * e[j];
            const int bx = k & 1, by = (k >> 1) & 1, bz = k >> 2;
            const scalar_t wx = bx ? f[0] : 1 - f[0];
            const scalar_t wy = by ? f[1] : 1 - f[1];
            const scalar_t wz = bz ? f[2] : 1 - f[2];
            dfx += (bx ? s : -s) * wy * wz;
            dfy += (by ? s : -s) * wx * wz;
            dfz += (bz ? s : -s) * wx * wy;
          }
          dx_l[3 * i] = dfx * res;
          dx_l[3 * i + 1] = dfy * res;
          dx_l[3 * i + 2] = dfz * res;
        }
      }
    }
  });
}

void check_inputs(const at::Tensor& x, const at::Tensor& table) {
  TORCH_CHECK(x.device().is_cpu() && table.device().is_cpu(), "the fused hash grid is CPU-only");
  TORCH_CHECK(x.dim() == 2 && x.size(1) == 3, "points must be [N, 3], got ", x.sizes());
  TORCH_CHECK(table.dim() == 2, "the table must be [T, F], got ", table.sizes());
  TORCH_CHECK(x.scalar_type() == table.scalar_type(), "points and table differ in dtype");
}

#define DDNERF_BY_WIDTH(F, KERNEL, ...)            \
  switch (F) {                                     \
    case 1: KERNEL<scalar_t, 1>(__VA_ARGS__); break; \
    case 2: KERNEL<scalar_t, 2>(__VA_ARGS__); break; \
    case 4: KERNEL<scalar_t, 4>(__VA_ARGS__); break; \
    case 8: KERNEL<scalar_t, 8>(__VA_ARGS__); break; \
    default: KERNEL<scalar_t, 0>(__VA_ARGS__);     \
  }

at::Tensor encode(const at::Tensor& x_in, const at::Tensor& table_in, at::IntArrayRef res,
                  at::IntArrayRef offsets, at::IntArrayRef sizes, at::IntArrayRef dense) {
  check_inputs(x_in, table_in);
  const auto levels = levels_of(res, offsets, sizes, dense);
  const at::Tensor x = x_in.contiguous(), table = table_in.contiguous();
  const int64_t n = x.size(0), feat = table.size(1);
  at::Tensor out = at::empty({n, static_cast<int64_t>(levels.size()) * feat}, table.options());
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "ddnerf_hashgrid_encode", [&] {
    DDNERF_BY_WIDTH(feat, forward_kernel, x.data_ptr<scalar_t>(), table.data_ptr<scalar_t>(),
                    out.data_ptr<scalar_t>(), n, feat, levels);
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor> encode_backward(const at::Tensor& grad_in,
                                                   const at::Tensor& x_in,
                                                   const at::Tensor& table_in, at::IntArrayRef res,
                                                   at::IntArrayRef offsets, at::IntArrayRef sizes,
                                                   at::IntArrayRef dense, bool need_table,
                                                   bool need_x) {
  check_inputs(x_in, table_in);
  const auto levels = levels_of(res, offsets, sizes, dense);
  const at::Tensor x = x_in.contiguous(), table = table_in.contiguous();
  const at::Tensor grad = grad_in.contiguous().to(table.scalar_type());
  const int64_t n = x.size(0), feat = table.size(1), L = static_cast<int64_t>(levels.size());
  TORCH_CHECK(grad.dim() == 2 && grad.size(0) == n && grad.size(1) == L * feat,
              "the output gradient must be [N, L F], got ", grad.sizes());
  at::Tensor dtable = need_table ? at::zeros_like(table) : at::Tensor();
  at::Tensor dx_levels = need_x ? at::empty({L, n, 3}, x.options()) : at::Tensor();
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "ddnerf_hashgrid_encode_backward", [&] {
    DDNERF_BY_WIDTH(feat, backward_kernel, grad.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(),
                    table.data_ptr<scalar_t>(),
                    need_table ? dtable.data_ptr<scalar_t>() : nullptr,
                    need_x ? dx_levels.data_ptr<scalar_t>() : nullptr, n, feat, levels);
  });
  at::Tensor dx = need_x ? dx_levels.sum(0) : at::zeros_like(x);
  if (!need_table) dtable = at::zeros_like(table);
  return {dtable, dx};
}

// Subnormal floats as zero (on) or not (off) on the calling thread: x86's MXCSR flush-to-zero
// (bit 15) and denormals-are-zero (bit 6), AArch64's FPCR flush-to-zero (bit 24). False where
// the CPU has neither.
bool set_thread_flush(bool on) {
#if defined(__SSE__) || defined(__x86_64__)
  const unsigned int bits = 0x8040;
  _mm_setcsr(on ? (_mm_getcsr() | bits) : (_mm_getcsr() & ~bits));
  return true;
#elif defined(__aarch64__)
  uint64_t fpcr;
  __asm__ __volatile__("mrs %0, fpcr" : "=r"(fpcr));
  fpcr = on ? (fpcr | (1ULL << 24)) : (fpcr & ~(1ULL << 24));
  __asm__ __volatile__("msr fpcr, %0" : : "r"(fpcr));
  return true;
#else
  (void)on;
  return false;
#endif
}

// torch.set_flush_denormal sets the flag on the calling thread only; torch's ops split their
// work over the calling thread's OpenMP team, whose threads persist between parallel regions.
// This sets it on every thread of that team (the same runtime: torch's libgomp, loaded first)
// and returns how many threads now have it.
int64_t flush_denormal_in_pool(bool on) {
  int64_t done = 0;
#pragma omp parallel reduction(+ : done)
  done += set_thread_flush(on) ? 1 : 0;
  return done;
}

}  // namespace

TORCH_LIBRARY(ddnerf_hashgrid, m) {
  m.def("flush_denormal_in_pool(bool on) -> int", &flush_denormal_in_pool);
  m.def(
      "encode(Tensor x, Tensor table, int[] resolutions, int[] offsets, int[] sizes, "
      "int[] dense) -> Tensor");
  m.def(
      "encode_backward(Tensor grad, Tensor x, Tensor table, int[] resolutions, int[] offsets, "
      "int[] sizes, int[] dense, bool need_table, bool need_x) -> (Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(ddnerf_hashgrid, CPU, m) {
  m.impl("encode", &encode);
  m.impl("encode_backward", &encode_backward);
}

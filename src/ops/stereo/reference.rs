//! The CPU references of the SGM stages: the test oracle and the cpu backend, bit for
//! bit what the kernels compute.

use super::{cost_words, directions, sum_words, Aggregate, CENSUS_RADIUS, INVALID_COST};
use crate::tensor::HostTensor;

/// Luminance of a packed RGB pixel, 0..=255 (BT.601 weights in 8-bit fixed point).
pub fn gray(p: u32) -> u32 {
    (77 * (p & 255) + 150 * ((p >> 8) & 255) + 29 * ((p >> 16) & 255) + 128) >> 8
}

/// The luminance of an image with clamped (border-replicating) reads.
struct GrayImage {
    w: usize,
    h: usize,
    g: Vec<u32>,
}

impl GrayImage {
    fn new(img: &HostTensor) -> Self {
        Self {
            w: img.shape[1],
            h: img.shape[0],
            g: img.as_u32().iter().map(|&p| gray(p)).collect(),
        }
    }
    fn at(&self, x: i64, y: i64) -> u32 {
        let y = y.clamp(0, self.h as i64 - 1) as usize;
        self.g[y * self.w + x.clamp(0, self.w as i64 - 1) as usize]
    }
    /// The 62 neighbours of `(x, y)` in the census window, row-major, centre skipped.
    fn neighbours(&self, x: i64, y: i64) -> impl Iterator<Item = u32> + '_ {
        let (rx, ry) = CENSUS_RADIUS;
        (-ry..=ry)
            .flat_map(move |dy| (-rx..=rx).map(move |dx| (dx, dy)))
            .filter(|&d| d != (0, 0))
            .map(move |(dx, dy)| self.at(x + dx as i64, y + dy as i64))
    }
}

/// Census bits of each pixel: bit k set when its k-th window neighbour is darker.
pub fn census(img: &HostTensor) -> HostTensor {
    let (h, w) = (img.shape[0], img.shape[1]);
    let gi = GrayImage::new(img);
    let mut out = vec![0u32; h * w * 2];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let c = gi.at(x, y);
            let o = (y as usize * w + x as usize) * 2;
            for (k, n) in gi.neighbours(x, y).enumerate() {
                if n < c {
                    out[o + k / 32] |= 1 << (k % 32);
                }
            }
        }
    }
    HostTensor::u32(&[h, w, 2], out)
}

pub fn cost(left: &HostTensor, right: &HostTensor, disparities: usize) -> HostTensor {
    let (h, w) = (left.shape[0], left.shape[1]);
    let (l, r) = (left.as_u32(), right.as_u32());
    let dw = cost_words(disparities);
    let mut out = vec![0u32; h * w * dw];
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            for d in 0..disparities {
                let c = if x < d {
                    INVALID_COST
                } else {
                    let q = p - d;
                    (l[2 * p] ^ r[2 * q]).count_ones() + (l[2 * p + 1] ^ r[2 * q + 1]).count_ones()
                };
                out[p * dw + d / 4] |= c << (8 * (d % 4));
            }
        }
    }
    HostTensor::u32(&[h, w, dw], out)
}

/// Unpacks the u8 costs of one pixel.
fn pixel_costs(cost: &[u32], p: usize, disparities: usize) -> impl Iterator<Item = u32> + '_ {
    let dw = cost_words(disparities);
    (0..disparities).map(move |d| (cost[p * dw + d / 4] >> (8 * (d % 4))) & 255)
}

/// The recursion of SGM along each path, pixel by pixel over the whole image:
/// `L(p, d) = C(p, d) + min(L(q, d), L(q, d±1) + P1, min_k L(q, k) + P2) - min_k L(q, k)`
/// with `q = p - r`, and `L(p, d) = C(p, d)` where `q` falls outside the image.
pub fn aggregate(cost: &HostTensor, g: &Aggregate) -> HostTensor {
    let (h, w) = (cost.shape[0], cost.shape[1]);
    let nd = g.disparities;
    let c = cost.as_u32();
    let mut sums = vec![0u32; h * w * nd];
    // Path costs of the previous row and of the current one, [W][D].
    let mut prev = vec![0u32; w * nd];
    let mut cur = vec![0u32; w * nd];
    for &(dx, dy) in directions(g.paths) {
        let ys: Vec<usize> = if dy < 0 {
            (0..h).rev().collect()
        } else {
            (0..h).collect()
        };
        let xs: Vec<usize> = if dx < 0 {
            (0..w).rev().collect()
        } else {
            (0..w).collect()
        };
        for &y in &ys {
            for &x in &xs {
                let (qx, qy) = (x as i64 - dx as i64, y as i64 - dy as i64);
                let inside = qx >= 0 && qx < w as i64 && qy >= 0 && qy < h as i64;
                let costs: Vec<u32> = pixel_costs(c, y * w + x, nd).collect();
                let out = x * nd;
                if !inside {
                    cur[out..out + nd].copy_from_slice(&costs);
                } else {
                    let q = qx as usize * nd;
                    let lq: Vec<u32> = if dy == 0 {
                        cur[q..q + nd].to_vec()
                    } else {
                        prev[q..q + nd].to_vec()
                    };
                    let m = *lq.iter().min().unwrap();
                    for d in 0..nd {
                        let mut best = lq[d].min(m + g.p2);
                        if d > 0 {
                            best = best.min(lq[d - 1] + g.p1);
                        }
                        if d + 1 < nd {
                            best = best.min(lq[d + 1] + g.p1);
                        }
                        cur[out + d] = costs[d] + best - m;
                    }
                }
                for d in 0..nd {
                    sums[(y * w + x) * nd + d] += cur[out + d];
                }
            }
            std::mem::swap(&mut prev, &mut cur);
        }
    }
    let sw = sum_words(nd);
    let mut packed = vec![0u32; h * w * sw];
    for p in 0..h * w {
        for d in 0..nd {
            packed[p * sw + d / 2] |= sums[p * nd + d] << (16 * (d % 2));
        }
    }
    HostTensor::u32(&[h, w, sw], packed)
}

fn pixel_sum(sums: &[u32], p: usize, d: usize, sw: usize) -> u32 {
    (sums[p * sw + d / 2] >> (16 * (d % 2))) & 0xffff
}

/// Winner-take-all: the disparity of least path sum (ties to the smaller), refined by
/// a parabola through it and its neighbours, or -1 when a sum two or more disparities
/// away is within `uniqueness` percent of it; the right image's disparity from the
/// same sums, `argmin_d S(x + d, y, d)`.
pub fn wta(sums: &HostTensor, disparities: usize, uniqueness: u32) -> (HostTensor, HostTensor) {
    let (h, w) = (sums.shape[0], sums.shape[1]);
    let s = sums.as_u32();
    let sw = sum_words(disparities);
    let mut left = vec![0f32; h * w];
    let mut right = vec![0u32; h * w];
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            let mut best = 0;
            let mut best_s = u32::MAX;
            for d in 0..disparities {
                let v = pixel_sum(s, p, d, sw);
                if v < best_s {
                    best_s = v;
                    best = d;
                }
            }
            let mut second = u32::MAX;
            for d in 0..disparities {
                if d + 1 < best || d > best + 1 {
                    second = second.min(pixel_sum(s, p, d, sw));
                }
            }
            let unique = second as u64 * (100 - uniqueness) as u64 >= best_s as u64 * 100;
            let mut disp = best as f32;
            if !unique {
                disp = -1.0;
            } else if best > 0 && best + 1 < disparities {
                let a = pixel_sum(s, p, best - 1, sw) as i32;
                let c = pixel_sum(s, p, best + 1, sw) as i32;
                let den = a + c - 2 * best_s as i32;
                if den > 0 {
                    disp += (a - c) as f32 / (2 * den) as f32;
                }
            }
            left[p] = disp;
            let mut rbest = 0;
            let mut rbest_s = u32::MAX;
            for d in 0..disparities.min(w - x) {
                let v = pixel_sum(s, p + d, d, sw);
                if v < rbest_s {
                    rbest_s = v;
                    rbest = d as u32;
                }
            }
            right[p] = rbest;
        }
    }
    (
        HostTensor::f32(&[h, w], left),
        HostTensor::u32(&[h, w], right),
    )
}

pub fn lr_check(left: &HostTensor, right: &HostTensor, max_diff: f32) -> HostTensor {
    let (h, w) = (left.shape[0], left.shape[1]);
    let (l, r) = (left.as_f32(), right.as_u32());
    let mut out = vec![-1f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let d = l[y * w + x];
            if d < 0.0 {
                continue;
            }
            let xr = x as i64 - (d + 0.5).floor() as i64;
            let di = (d + 0.5).floor();
            if xr >= 0 && (di - r[y * w + xr as usize] as f32).abs() <= max_diff {
                out[y * w + x] = d;
            }
        }
    }
    HostTensor::f32(&[h, w], out)
}

/// The disparity where the summed luminance difference of a pixel to its window
/// neighbours reaches `62 * min_contrast`, else -1.
pub fn texture(img: &HostTensor, disp: &HostTensor, min_contrast: u32) -> HostTensor {
    let (h, w) = (img.shape[0], img.shape[1]);
    let gi = GrayImage::new(img);
    let mut out = disp.as_f32().to_vec();
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let c = gi.at(x, y);
            let sum: u32 = gi.neighbours(x, y).map(|n| n.abs_diff(c)).sum();
            if sum < min_contrast * 62 {
                out[y as usize * w + x as usize] = -1.0;
            }
        }
    }
    HostTensor::f32(&[h, w], out)
}

pub fn median3(disp: &HostTensor) -> HostTensor {
    let (h, w) = (disp.shape[0], disp.shape[1]);
    let d = disp.as_f32();
    let mut out = vec![-1f32; h * w];
    for y in 0..h {
        for x in 0..w {
            if d[y * w + x] < 0.0 {
                continue;
            }
            let mut v = Vec::with_capacity(9);
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let e = d[yy * w + xx];
                    if e >= 0.0 {
                        v.push(e);
                    }
                }
            }
            v.sort_by(f32::total_cmp);
            out[y * w + x] = v[(v.len() - 1) / 2];
        }
    }
    HostTensor::f32(&[h, w], out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn census_of_a_step_edge() {
        // Left half dark, right half bright: the centre pixel just right of the edge sees
        // its left neighbours darker (bit set), all others not.
        let (h, w) = (7, 10);
        let px: Vec<u32> = (0..h * w)
            .map(|i| if i % w < 5 { 0 } else { 0x00ff_ffff })
            .collect();
        let c = census(&HostTensor::u32(&[h, w], px));
        let bits = &c.as_u32()[(3 * w + 5) * 2..(3 * w + 5) * 2 + 2];
        // Window columns dx = -4..-1 (4 of 9 per row) are dark: 7 rows x 4 = 28 bits.
        assert_eq!(bits[0].count_ones() + bits[1].count_ones(), 28);
    }
}

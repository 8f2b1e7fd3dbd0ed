//! The Intel Berkeley lab temperature field (paper, Sec. 8.3.1): the mote locations and
//! the ten-minute window of the repository's `data/intel-lab/` (compiled in), their
//! loader, the thin-plate spline that is the ground truth, and the marginal-likelihood
//! fit of the lengthscale and prior precision.
//!
//! The loader refuses a missing file, a malformed line, a mote outside 1–54, a mote of
//! the window without a location, or a mean temperature outside 0–50 °C (the known bad
//! readings of the data set are far outside it), naming the file and the line.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use super::MonitoringConfig;

/// The mote locations as distributed with the data set.
pub const MOTE_LOCS: &str = include_str!("../../../data/intel-lab/mote_locs.txt");
/// The ten-minute window: one mean temperature per reporting mote.
pub const WINDOW: &str = include_str!("../../../data/intel-lab/window.csv");

/// Why the Intel data were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntelError {
    /// A file could not be read.
    #[error("{file}: {reason}")]
    Read {
        /// The file.
        file: String,
        /// The I/O error.
        reason: String,
    },
    /// A line is malformed or out of range.
    #[error("{file}:{line}: {reason}")]
    Line {
        /// The file.
        file: String,
        /// The line (1-based).
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// One mote of the window: id, location in meters, mean temperature in °C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mote {
    /// Mote id (1–54).
    pub id: u32,
    /// x in meters.
    pub x: f64,
    /// y in meters.
    pub y: f64,
    /// Mean temperature of the window (°C).
    pub temperature: f64,
}

fn line_err(file: &str, line: usize, reason: impl Into<String>) -> IntelError {
    IntelError::Line {
        file: file.to_string(),
        line,
        reason: reason.into(),
    }
}

fn number(file: &str, line: usize, what: &str, tok: &str) -> Result<f64, IntelError> {
    match tok.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(line_err(file, line, format!("{what} {tok:?} is not a finite number"))),
    }
}

fn mote_id(file: &str, line: usize, tok: &str) -> Result<u32, IntelError> {
    match tok.trim().parse::<u32>() {
        Ok(id) if (1..=54).contains(&id) => Ok(id),
        _ => Err(line_err(file, line, format!("mote id {tok:?} is not one of 1..=54"))),
    }
}

/// Parse `mote_locs.txt` (`moteid x y`, single spaces): id → (x, y).
pub fn parse_locations(file: &str, text: &str) -> Result<Vec<(u32, f64, f64)>, IntelError> {
    let mut out = Vec::new();
    for (k, l) in text.lines().enumerate() {
        let line = k + 1;
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(' ').collect();
        if f.len() != 3 {
            return Err(line_err(
                file,
                line,
                format!("{} fields, expected 3 (moteid x y)", f.len()),
            ));
        }
        let id = mote_id(file, line, f[0])?;
        if out.iter().any(|m: &(u32, f64, f64)| m.0 == id) {
            return Err(line_err(file, line, format!("mote {id} listed twice")));
        }
        out.push((id, number(file, line, "x", f[1])?, number(file, line, "y", f[2])?));
    }
    if out.is_empty() {
        return Err(line_err(file, 1, "no mote locations"));
    }
    Ok(out)
}

/// Parse `window.csv` (`moteid,x,y,temperature,count` with that header) against the
/// locations: the motes of the window, with the locations of `mote_locs.txt`.
pub fn parse_window(file: &str, text: &str, locations: &[(u32, f64, f64)]) -> Result<Vec<Mote>, IntelError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == "moteid,x,y,temperature,count" => {}
        _ => return Err(line_err(file, 1, "the header is not moteid,x,y,temperature,count")),
    }
    let mut out: Vec<Mote> = Vec::new();
    for (k, l) in lines {
        let line = k + 1;
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != 5 {
            return Err(line_err(file, line, format!("{} fields, expected 5", f.len())));
        }
        let id = mote_id(file, line, f[0])?;
        let Some(&(_, x, y)) = locations.iter().find(|m| m.0 == id) else {
            return Err(line_err(file, line, format!("mote {id} has no location")));
        };
        let t = number(file, line, "temperature", f[3])?;
        if !(0.0..=50.0).contains(&t) {
            return Err(line_err(
                file,
                line,
                format!("temperature {t} °C is outside 0..=50 (a bad reading)"),
            ));
        }
        match f[4].trim().parse::<u32>() {
            Ok(c) if c > 0 => {}
            _ => {
                return Err(line_err(
                    file,
                    line,
                    format!("count {:?} is not a positive integer", f[4]),
                ));
            }
        }
        if out.iter().any(|m| m.id == id) {
            return Err(line_err(file, line, format!("mote {id} listed twice")));
        }
        out.push(Mote {
            id,
            x,
            y,
            temperature: t,
        });
    }
    if out.len() < 3 {
        return Err(line_err(file, 1, format!("{} motes: need at least 3", out.len())));
    }
    Ok(out)
}

/// The compiled-in window with its locations.
pub fn embedded() -> Result<Vec<Mote>, IntelError> {
    let locs = parse_locations("data/intel-lab/mote_locs.txt", MOTE_LOCS)?;
    parse_window("data/intel-lab/window.csv", WINDOW, &locs)
}

/// The window from the two files of `dir` (`mote_locs.txt`, `window.csv`).
pub fn load_dir(dir: &Path) -> Result<Vec<Mote>, IntelError> {
    let read = |name: &str| {
        let p = dir.join(name);
        std::fs::read_to_string(&p).map_err(|e| IntelError::Read {
            file: p.display().to_string(),
            reason: e.to_string(),
        })
    };
    let (lp, wp) = (dir.join("mote_locs.txt"), dir.join("window.csv"));
    let locs = parse_locations(&lp.display().to_string(), &read("mote_locs.txt")?)?;
    parse_window(&wp.display().to_string(), &read("window.csv")?, &locs)
}

/// The motes in the unit square (per-axis min-max over the motes) with standardized
/// temperatures (mean 0, variance 1 over the motes).
pub fn to_unit_square(motes: &[Mote]) -> Vec<[f64; 3]> {
    let lo = |f: fn(&Mote) -> f64| motes.iter().map(f).fold(f64::INFINITY, f64::min);
    let hi = |f: fn(&Mote) -> f64| motes.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
    let (x0, x1, y0, y1) = (lo(|m| m.x), hi(|m| m.x), lo(|m| m.y), hi(|m| m.y));
    let n = motes.len() as f64;
    let mean = motes.iter().map(|m| m.temperature).sum::<f64>() / n;
    let sd = (motes.iter().map(|m| (m.temperature - mean).powi(2)).sum::<f64>() / n).sqrt();
    let scale = |v: f64, a: f64, b: f64| if b > a { (v - a) / (b - a) } else { 0.5 };
    motes
        .iter()
        .map(|m| {
            [
                scale(m.x, x0, x1),
                scale(m.y, y0, y1),
                if sd > 0.0 { (m.temperature - mean) / sd } else { 0.0 },
            ]
        })
        .collect()
}

/// The thin-plate spline through points `(x, y, z)`:
/// `s(p) = a₀ + a₁x + a₂y + Σ wᵢ U(‖p − pᵢ‖)`, `U(r) = r² ln r`, interpolating exactly
/// with `Σ wᵢ = Σ wᵢxᵢ = Σ wᵢyᵢ = 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct ThinPlateSpline {
    centres: Vec<[f64; 2]>,
    w: Vec<f64>,
    a: [f64; 3],
}

fn tps_kernel(r: f64) -> f64 {
    if r > 0.0 { r * r * r.ln() } else { 0.0 }
}

impl ThinPlateSpline {
    /// Fit to `points`; `None` if the system is singular (fewer than 3 points not on a line).
    pub fn fit(points: &[[f64; 3]]) -> Option<Self> {
        let n = points.len();
        let mut a = DMatrix::zeros(n + 3, n + 3);
        let mut b = DVector::zeros(n + 3);
        for (i, p) in points.iter().enumerate() {
            for (j, q) in points.iter().enumerate() {
                a[(i, j)] = tps_kernel(super::dist([p[0], p[1]], [q[0], q[1]]));
            }
            for (k, v) in [1.0, p[0], p[1]].into_iter().enumerate() {
                a[(i, n + k)] = v;
                a[(n + k, i)] = v;
            }
            b[i] = p[2];
        }
        let x = a.lu().solve(&b)?;
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(Self {
            centres: points.iter().map(|p| [p[0], p[1]]).collect(),
            w: x.as_slice()[..n].to_vec(),
            a: [x[n], x[n + 1], x[n + 2]],
        })
    }

    /// The spline at `p`.
    pub fn eval(&self, p: [f64; 2]) -> f64 {
        let mut s = self.a[0] + self.a[1] * p[0] + self.a[2] * p[1];
        for (c, w) in self.centres.iter().zip(&self.w) {
            s += w * tps_kernel(super::dist(p, *c));
        }
        s
    }
}

/// The fitted hyperparameters of the feature model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Lengthscale ℓ.
    pub lengthscale: f64,
    /// Prior precision λ₀.
    pub prior_precision: f64,
    /// The log marginal likelihood there (nats).
    pub log_ml: f64,
}

/// Log marginal likelihood of the motes of `cfg` under the feature model with
/// lengthscale `l`, prior precision `lambda` and noise `cfg.noise_sd`:
/// `z ~ N(0, ΦΦᵀ/λ + σ²I)`.
pub fn log_marginal_likelihood(cfg: &MonitoringConfig, l: f64, lambda: f64) -> f64 {
    let n = cfg.motes.len();
    let phi: Vec<Vec<f64>> = cfg
        .motes
        .iter()
        .map(|p| super::dense_features(cfg.centres, l, [p[0], p[1]]))
        .collect();
    let mut c = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..=i {
            let k: f64 = phi[i].iter().zip(&phi[j]).map(|(a, b)| a * b).sum::<f64>() / lambda;
            c[(i, j)] = k;
            c[(j, i)] = k;
        }
        c[(i, i)] += cfg.noise_sd * cfg.noise_sd;
    }
    let z = DVector::from_iterator(n, cfg.motes.iter().map(|p| p[2]));
    let Some(chol) = c.cholesky() else {
        return f64::NEG_INFINITY;
    };
    let alpha = chol.solve(&z);
    -0.5 * z.dot(&alpha) - 0.5 * chol.ln_determinant() - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln()
}

/// Maximize the marginal likelihood over ℓ ∈ {0.02, 0.025, …, 0.30} and
/// λ₀ ∈ {10^(−2 + k/20) : k = 0..=80} (a grid search; first maximum in that order).
pub fn fit(cfg: &MonitoringConfig) -> Fit {
    let mut best = Fit {
        lengthscale: f64::NAN,
        prior_precision: f64::NAN,
        log_ml: f64::NEG_INFINITY,
    };
    for li in 0..=56 {
        let l = 0.02 + 0.005 * f64::from(li);
        for k in 0..=80 {
            let lambda = 10f64.powf(-2.0 + f64::from(k) / 20.0);
            let v = log_marginal_likelihood(cfg, l, lambda);
            if v > best.log_ml {
                best = Fit {
                    lengthscale: l,
                    prior_precision: lambda,
                    log_ml: v,
                };
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_window_has_52_motes_in_the_unit_square() {
        let m = embedded().unwrap();
        assert_eq!(m.len(), 52);
        assert!(m.iter().all(|m| m.id != 5 && m.id != 15));
        let u = to_unit_square(&m);
        for p in &u {
            assert!((0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]));
        }
        let mean: f64 = u.iter().map(|p| p[2]).sum::<f64>() / 52.0;
        let var: f64 = u.iter().map(|p| (p[2] - mean).powi(2)).sum::<f64>() / 52.0;
        assert!(mean.abs() < 1e-12 && (var - 1.0).abs() < 1e-12);
    }

    #[test]
    fn malformed_files_are_refused_by_file_and_line() {
        let locs = parse_locations("locs", "1 2.0 3.0\n2 4.0 5.0\n3 1.0 1.0\n").unwrap();
        let e = parse_locations("locs", "1 2.0 3.0\n2 x 5.0\n").unwrap_err();
        assert_eq!(e.to_string(), "locs:2: x \"x\" is not a finite number");
        let e = parse_locations("locs", "1 2.0 3.0\n99 1 1\n").unwrap_err();
        assert!(e.to_string().starts_with("locs:2: mote id"), "{e}");
        let h = "moteid,x,y,temperature,count\n";
        let ok = format!("{h}1,2,3,20.0,4\n2,4,5,21.0,3\n3,1,1,19,2\n");
        assert_eq!(parse_window("w", &ok, &locs).unwrap().len(), 3);
        let e = parse_window("w", &format!("{h}1,2,3,20.0,4\n2,4,5,122.0,3\n"), &locs).unwrap_err();
        assert!(e.to_string().starts_with("w:3: temperature 122"), "{e}");
        let e = parse_window("w", &format!("{h}1,2,3,20.0\n"), &locs).unwrap_err();
        assert_eq!(e.to_string(), "w:2: 4 fields, expected 5");
        let e = parse_window("w", &format!("{h}7,2,3,20.0,1\n"), &locs).unwrap_err();
        assert_eq!(e.to_string(), "w:2: mote 7 has no location");
        let e = parse_window("w", "id,t\n", &locs).unwrap_err();
        assert!(e.to_string().starts_with("w:1:"), "{e}");
        let e = load_dir(Path::new("/nonexistent-fedaif-dir")).unwrap_err();
        assert!(e.to_string().contains("mote_locs.txt"), "{e}");
    }

    #[test]
    fn the_spline_interpolates_and_reproduces_planes() {
        let pts: Vec<[f64; 3]> = (0..12)
            .map(|k| {
                let (x, y) = ((k % 4) as f64 / 3.0, (k / 4) as f64 / 2.0 + 0.1 * (k % 4) as f64);
                [x, y, 1.0 + 2.0 * x - 0.5 * y]
            })
            .collect();
        let s = ThinPlateSpline::fit(&pts).unwrap();
        assert!((s.eval([0.37, 0.61]) - (1.0 + 0.74 - 0.305)).abs() < 1e-9);
        let mut bumpy = pts.clone();
        bumpy[5][2] += 3.0;
        let s = ThinPlateSpline::fit(&bumpy).unwrap();
        for p in &bumpy {
            assert!((s.eval([p[0], p[1]]) - p[2]).abs() < 1e-9);
        }
    }
}

//! Procedurally generated indoor scenes: equirectangular HDR panoramas of furnished rooms, a
//! training-only source of scene diversity (the trainer issue's "procedurally generated scenes
//! from the simulator, if it measurably helps on unseen real scenes").
//!
//! Indoor panoramas are where the image branch fails most on scenes it never saw (README:
//! 46-69° per indoor validation and test scene against 22-31° outdoors), and the shared data has
//! few of them. A room here is an axis-aligned box (3-12 m a side, 2.4-4.5 m high; one in eight
//! a hall up to 24 m × 8 m), the camera 1.0-1.8 m above the floor somewhere inside it, and:
//! furniture standing on the floor (cabinets and bookshelves against a wall, tables on legs,
//! sofas with a backrest, crates), at the room's orientation or turned; doors, windows that show
//! a sky, a horizon and a ground outside, pictures, skirting boards; floors of planks, tiles,
//! carpet or concrete, walls plain, papered, brick, tiled or boarded, ceilings plain, paneled or
//! boarded; ceiling lamps (discs or panels). Lighting: the lamps and the windows as point lights
//! with the furniture's shadows, an ambient term darkened in corners and beside the furniture.
//! Colours are picked in sRGB and converted to linear light. Gravity is exact by construction —
//! the floor is level and the walls are plumb, as in a panorama captured level — so every
//! label of a session simulated in it is exact.
//!
//! Rendered by ray casting with 2 × 2 samples per pixel (rows in parallel), written as Radiance
//! `.hdr` named `procroom-s<seed>-<index>.hdr` (each its own scene for the split, see
//! [`crate::panorama::scene_of`]) so that `gravcal simulate` renders it like any HDR panorama.
//! One room depends only on (seed, index): reruns and `--count` changes reproduce every file.
use std::path::{Path, PathBuf};

use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::sim::SimRng;
use rayon::prelude::*;

use crate::atomic::write_atomic;
use crate::panorama::{Panorama, linear_to_srgb, srgb_to_linear};

/// Why procedural scenes could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ProceduralSceneError {
    /// Settings out of range.
    #[error("procedural scenes: {0}")]
    Settings(String),
    /// Writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Random stream offset of the rooms (one stream per room index).
const ROOM_STREAM: u64 = 0x7072_6f63_726f_6f6d;

/// File stem of room `index` of `seed`.
pub fn room_name(seed: u64, index: usize) -> String {
    format!("procroom-s{seed}-{index:03}")
}

type Rgb = [f32; 3];

fn rgb_linear(srgb: Rgb) -> Rgb {
    srgb.map(srgb_to_linear)
}

fn scale(c: Rgb, k: f32) -> Rgb {
    c.map(|x| x * k)
}

fn mul(a: Rgb, b: Rgb) -> Rgb {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

fn add(a: Rgb, b: Rgb) -> Rgb {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn lerp(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Integer hash to [0, 1).
fn hash(a: i64, b: i64, seed: u64) -> f32 {
    let mut x = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    x ^= x >> 33;
    x = x.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    x ^= x >> 33;
    x = x.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    x ^= x >> 33;
    (x >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1) on a unit lattice.
fn value_noise(x: f64, y: f64, seed: u64) -> f32 {
    let (ix, iy) = (x.floor(), y.floor());
    let (fx, fy) = ((x - ix) as f32, (y - iy) as f32);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (ix as i64, iy as i64);
    let a = hash(ix, iy, seed) + (hash(ix + 1, iy, seed) - hash(ix, iy, seed)) * sx;
    let b = hash(ix, iy + 1, seed) + (hash(ix + 1, iy + 1, seed) - hash(ix, iy + 1, seed)) * sx;
    a + (b - a) * sy
}

/// Three octaves of value noise, in [0, 1).
fn fbm(x: f64, y: f64, seed: u64) -> f32 {
    value_noise(x, y, seed) * 0.57
        + value_noise(2.03 * x, 2.03 * y, seed ^ 1) * 0.29
        + value_noise(4.1 * x, 4.1 * y, seed ^ 2) * 0.14
}

/// A surface texture in surface coordinates (metres): `u` along the surface, `v` across it
/// (height on walls).
#[derive(Clone, Copy, Debug)]
enum Pattern {
    Plain,
    /// Boards of width `w` along `u` (floors, boarded walls and ceilings), joints every `len`.
    Planks {
        w: f64,
        len: f64,
        along_u: bool,
    },
    /// Square tiles with grout lines.
    Tiles {
        size: f64,
        grout: f64,
    },
    /// Vertical wallpaper stripes.
    Stripes {
        w: f64,
    },
    /// Running-bond brick.
    Brick {
        w: f64,
        h: f64,
    },
    /// A grid of ceiling panels.
    Panels {
        size: f64,
    },
    /// Shelf boards every `pitch` (front of a bookshelf), dark gaps between.
    Shelves {
        pitch: f64,
    },
}

#[derive(Clone, Copy, Debug)]
struct Material {
    base: Rgb,
    alt: Rgb,
    pattern: Pattern,
    noise: f32,
    seed: u64,
}

impl Material {
    fn albedo(&self, u: f64, v: f64) -> Rgb {
        let n = fbm(u * 3.0, v * 3.0, self.seed);
        let grain = 1.0 + self.noise * (n - 0.5) * 2.0;
        let c = match self.pattern {
            Pattern::Plain => self.base,
            Pattern::Planks { w, len, along_u } => {
                let (a, b) = if along_u { (u, v) } else { (v, u) };
                let row = (b / w).floor() as i64;
                let shift = hash(row, 7, self.seed) as f64 * len;
                let col = ((a + shift) / len).floor() as i64;
                let fb = (b / w).fract().abs();
                let fa = ((a + shift) / len).fract().abs();
                if fb < 0.04 || fa < 0.01 {
                    scale(self.base, 0.35)
                } else {
                    let t = hash(row, col, self.seed);
                    let streak = fbm(a * 0.7, b * 25.0, self.seed ^ 9);
                    scale(lerp(self.base, self.alt, t), 0.8 + 0.4 * streak)
                }
            }
            Pattern::Tiles { size, grout } => {
                let (fu, fv) = ((u / size).rem_euclid(1.0), (v / size).rem_euclid(1.0));
                let g = grout / size;
                if fu < g || fv < g {
                    self.alt
                } else {
                    let t = hash(
                        (u / size).floor() as i64,
                        (v / size).floor() as i64,
                        self.seed,
                    );
                    scale(self.base, 0.9 + 0.2 * t)
                }
            }
            Pattern::Stripes { w } => {
                if ((u / w).floor() as i64).rem_euclid(2) == 0 {
                    self.base
                } else {
                    self.alt
                }
            }
            Pattern::Brick { w, h } => {
                let row = (v / h).floor() as i64;
                let shift = if row.rem_euclid(2) == 0 { 0.0 } else { 0.5 * w };
                let (fu, fv) = (((u + shift) / w).rem_euclid(1.0), (v / h).rem_euclid(1.0));
                if fu < 0.05 || fv < 0.15 {
                    self.alt
                } else {
                    let t = hash(((u + shift) / w).floor() as i64, row, self.seed);
                    scale(self.base, 0.75 + 0.5 * t)
                }
            }
            Pattern::Panels { size } => {
                let (fu, fv) = ((u / size).rem_euclid(1.0), (v / size).rem_euclid(1.0));
                if fu < 0.03 || fv < 0.03 {
                    self.alt
                } else {
                    self.base
                }
            }
            Pattern::Shelves { pitch } => {
                let f = (v / pitch).rem_euclid(1.0);
                if f > 0.1 {
                    // Books: vertical strips of random colours between the boards.
                    let k = (u / 0.035).floor() as i64;
                    let row = (v / pitch).floor() as i64;
                    let t = hash(k, row, self.seed);
                    if hash(k, row + 100, self.seed) < 0.25 || f > 0.85 {
                        scale(self.base, 0.25)
                    } else {
                        lerp(self.alt, [t, 1.0 - t, 0.5 * t], 0.4)
                    }
                } else {
                    self.base
                }
            }
        };
        c.map(|x| (x * grain).clamp(0.0, 0.95))
    }
}

/// What is on a wall: windows (see-through), doors, pictures.
#[derive(Clone, Copy, Debug)]
enum DecalKind {
    Window {
        frame: Rgb,
        bars_u: u32,
        bars_v: u32,
    },
    Door {
        leaf: Rgb,
        frame: Rgb,
    },
    Picture {
        frame: Rgb,
        a: Rgb,
        b: Rgb,
        split: f64,
    },
}

#[derive(Clone, Copy, Debug)]
struct Decal {
    wall: usize,
    u0: f64,
    u1: f64,
    /// Height above the floor.
    h0: f64,
    h1: f64,
    kind: DecalKind,
}

/// An upright box (furniture), turned by `yaw` about the vertical.
#[derive(Clone, Copy, Debug)]
struct Block {
    centre: Vector3<f64>,
    half: Vector3<f64>,
    cos: f64,
    sin: f64,
    material: Material,
    /// Material of the face pointing along local +x (the front of shelves), if different.
    front: Option<Material>,
}

impl Block {
    fn local_of(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x + self.sin * v.y,
            -self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    fn world_of(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x - self.sin * v.y,
            self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    /// Ray parameter of the entry and the local axis (0-2) and sign of the face hit.
    fn hit(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, usize, f64)> {
        let o = self.local_of(&(o - self.centre));
        let d = self.local_of(d);
        let (mut t0, mut t1, mut axis, mut sign) = (f64::NEG_INFINITY, f64::INFINITY, 0, 1.0);
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if o[k].abs() > self.half[k] {
                    return None;
                }
                continue;
            }
            let (a, b) = ((-self.half[k] - o[k]) / d[k], (self.half[k] - o[k]) / d[k]);
            let (near, far) = if a < b { (a, b) } else { (b, a) };
            if near > t0 {
                t0 = near;
                axis = k;
                sign = -d[k].signum();
            }
            t1 = t1.min(far);
        }
        (t0 <= t1 && t0 > 1e-6).then_some((t0, axis, sign))
    }

    /// Horizontal distance from a point to the footprint (0 inside).
    fn footprint_distance(&self, p: &Vector3<f64>) -> f64 {
        let l = self.local_of(&(p - self.centre));
        let dx = (l.x.abs() - self.half.x).max(0.0);
        let dy = (l.y.abs() - self.half.y).max(0.0);
        (dx * dx + dy * dy).sqrt()
    }
}

#[derive(Clone, Copy, Debug)]
struct Light {
    pos: Vector3<f64>,
    power: Rgb,
}

/// A ceiling lamp's emitting shape.
#[derive(Clone, Copy, Debug)]
struct Lamp {
    x: f64,
    y: f64,
    /// Disc radius, or half sizes of a panel.
    rx: f64,
    ry: f64,
    disc: bool,
    emission: Rgb,
}

/// The world seen through the windows: a sky over a horizon at the camera's height, a treeline
/// or skyline above it, a ground below.
#[derive(Clone, Copy, Debug)]
struct Outside {
    zenith: Rgb,
    horizon: Rgb,
    ground: Rgb,
    skyline: Rgb,
    skyline_height: f32,
    seed: u64,
}

impl Outside {
    fn radiance(&self, d: &Vector3<f64>) -> Rgb {
        let lon = d.y.atan2(d.x);
        let el = d.z.clamp(-1.0, 1.0).asin() as f32;
        let bump = self.skyline_height * fbm(lon * 6.0, 0.5, self.seed);
        if el < 0.0 {
            self.ground
        } else if el < bump {
            self.skyline
        } else {
            lerp(self.horizon, self.zenith, (el / 1.2).min(1.0))
        }
    }
}

/// Which surface a ray from the camera meets first (for tests and shading).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Floor,
    Ceiling,
    /// Wall 0: x = min, 1: x = max, 2: y = min, 3: y = max.
    Wall(usize),
    /// A piece of furniture.
    Furniture,
}

/// One procedural room; the camera is at the origin, Z up.
#[derive(Clone, Debug)]
pub struct Room {
    min: Vector3<f64>,
    max: Vector3<f64>,
    floor: Material,
    wall: Material,
    ceiling: Material,
    skirting: (f64, Rgb),
    decals: Vec<Decal>,
    blocks: Vec<Block>,
    lights: Vec<Light>,
    lamps: Vec<Lamp>,
    outside: Outside,
    ambient: Rgb,
}

fn pick_colour(rng: &mut SimRng, kind: u32) -> Rgb {
    // kind 0: walls, 1: wood, 2: furniture, 3: floor stone / carpet
    let srgb = match kind {
        0 => {
            let r = rng.uniform();
            if r < 0.45 {
                let w = rng.range(0.78, 0.93) as f32;
                let warm = rng.range(-0.03, 0.04) as f32;
                [w + warm, w, w - warm]
            } else if r < 0.75 {
                let h = rng.uniform() as f32;
                hsv(h, rng.range(0.08, 0.3) as f32, rng.range(0.6, 0.9) as f32)
            } else if r < 0.9 {
                let g = rng.range(0.35, 0.7) as f32;
                [g, g, g * rng.range(0.95, 1.05) as f32]
            } else {
                let h = rng.uniform() as f32;
                hsv(h, rng.range(0.3, 0.7) as f32, rng.range(0.3, 0.8) as f32)
            }
        }
        1 => {
            let v = rng.range(0.25, 0.8) as f32;
            hsv(rng.range(0.05, 0.11) as f32, rng.range(0.35, 0.7) as f32, v)
        }
        2 => {
            let r = rng.uniform();
            if r < 0.3 {
                // wood, back in sRGB to be converted once below
                pick_colour(rng, 1).map(linear_to_srgb)
            } else if r < 0.55 {
                let g = rng.range(0.05, 0.95) as f32;
                [g, g, g]
            } else {
                hsv(
                    rng.uniform() as f32,
                    rng.range(0.1, 0.8) as f32,
                    rng.range(0.2, 0.9) as f32,
                )
            }
        }
        _ => {
            let g = rng.range(0.25, 0.8) as f32;
            hsv(
                rng.uniform() as f32,
                rng.range(0.0, 0.35) as f32,
                g * rng.range(0.85, 1.0) as f32,
            )
        }
    };
    rgb_linear(srgb)
}

fn hsv(h: f32, s: f32, v: f32) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// Tiles with a size and a grout width drawn from these ranges (metres), in that order.
fn tiles(rng: &mut SimRng, size: (f64, f64), grout: (f64, f64)) -> Pattern {
    let size = rng.range(size.0, size.1);
    Pattern::Tiles {
        size,
        grout: rng.range(grout.0, grout.1),
    }
}

fn material(rng: &mut SimRng, surface: Surface) -> Material {
    let seed = rng.next_u64();
    let r = rng.uniform();
    let (base, alt, pattern, noise) = match surface {
        Surface::Floor => {
            if r < 0.4 {
                let base = pick_colour(rng, 1);
                let alt = pick_colour(rng, 1);
                let w = rng.range(0.08, 0.25);
                let pattern = Pattern::Planks {
                    w,
                    len: rng.range(0.8, 2.4),
                    along_u: rng.uniform() < 0.5,
                };
                (base, lerp(base, alt, 0.3), pattern, 0.15)
            } else if r < 0.65 {
                let base = pick_colour(rng, 3);
                let grout = scale(pick_colour(rng, 3), 0.6);
                (base, grout, tiles(rng, (0.2, 0.8), (0.004, 0.012)), 0.08)
            } else if r < 0.85 {
                let base = pick_colour(rng, 3);
                (base, base, Pattern::Plain, 0.3)
            } else {
                let g = rng.range(0.3, 0.6) as f32;
                let base = rgb_linear([g, g * 0.98, g * 0.95]);
                (base, base, Pattern::Plain, 0.5)
            }
        }
        Surface::Ceiling => {
            let w = rng.range(0.8, 0.95) as f32;
            let base = rgb_linear([w, w, w * 0.98]);
            if r < 0.7 {
                (base, base, Pattern::Plain, 0.05)
            } else if r < 0.9 {
                let pattern = Pattern::Panels {
                    size: rng.range(0.6, 1.2),
                };
                (base, scale(base, 0.55), pattern, 0.05)
            } else {
                let wood = pick_colour(rng, 1);
                let pattern = Pattern::Planks {
                    w: rng.range(0.1, 0.2),
                    len: 50.0,
                    along_u: rng.uniform() < 0.5,
                };
                (wood, wood, pattern, 0.2)
            }
        }
        _ => {
            let base = pick_colour(rng, 0);
            if r < 0.55 {
                (base, base, Pattern::Plain, 0.06)
            } else if r < 0.67 {
                let alt = lerp(base, pick_colour(rng, 0), 0.5);
                let pattern = Pattern::Stripes {
                    w: rng.range(0.05, 0.3),
                };
                (base, alt, pattern, 0.05)
            } else if r < 0.79 {
                let brick = rgb_linear(hsv(
                    rng.range(0.0, 0.08) as f32,
                    rng.range(0.3, 0.7) as f32,
                    rng.range(0.35, 0.75) as f32,
                ));
                let mortar = rgb_linear([0.7, 0.68, 0.64]);
                let pattern = Pattern::Brick {
                    w: rng.range(0.2, 0.3),
                    h: rng.range(0.06, 0.09),
                };
                (brick, mortar, pattern, 0.15)
            } else if r < 0.9 {
                let grout = scale(base, 0.6);
                (base, grout, tiles(rng, (0.1, 0.4), (0.003, 0.008)), 0.04)
            } else {
                let wood = pick_colour(rng, 1);
                let pattern = Pattern::Planks {
                    w: rng.range(0.08, 0.2),
                    len: 50.0,
                    along_u: false,
                };
                (wood, wood, pattern, 0.15)
            }
        }
    };
    Material {
        base,
        alt,
        pattern,
        noise,
        seed,
    }
}

fn furniture_material(rng: &mut SimRng) -> Material {
    let seed = rng.next_u64();
    let base = pick_colour(rng, 2);
    Material {
        base,
        alt: base,
        pattern: Pattern::Plain,
        noise: rng.range(0.02, 0.2) as f32,
        seed,
    }
}

impl Room {
    /// Draws room `index` of `seed`.
    pub fn generate(seed: u64, index: usize) -> Room {
        let mut rng = SimRng::new(seed, ROOM_STREAM.wrapping_add(index as u64));
        let hall = rng.uniform() < 0.125;
        let (sx, sy, height) = if hall {
            (
                rng.range(8.0, 24.0),
                rng.range(8.0, 24.0),
                rng.range(4.0, 8.0),
            )
        } else if rng.uniform() < 0.15 {
            // a corridor
            (
                rng.range(1.6, 2.6),
                rng.range(6.0, 16.0),
                rng.range(2.4, 3.2),
            )
        } else {
            (
                rng.range(3.0, 12.0),
                rng.range(3.0, 12.0),
                rng.range(2.4, 4.5),
            )
        };
        let cam_h = rng.range(1.0, 1.8).min(height - 0.4);
        let cx = rng.range(0.2, 0.8) * sx;
        let cy = rng.range(0.2, 0.8) * sy;
        let min = Vector3::new(-cx, -cy, -cam_h);
        let max = Vector3::new(sx - cx, sy - cy, height - cam_h);
        let floor = material(&mut rng, Surface::Floor);
        let wall = material(&mut rng, Surface::Wall(0));
        let ceiling = material(&mut rng, Surface::Ceiling);
        let skirting = if rng.uniform() < 0.7 {
            let c = if rng.uniform() < 0.5 {
                rgb_linear([0.9, 0.9, 0.88])
            } else {
                pick_colour(&mut rng, 1)
            };
            (rng.range(0.06, 0.15), c)
        } else {
            (0.0, [0.0; 3])
        };
        let day = rng.uniform() < 0.6;
        let sky_b = if day {
            rng.range(4.0, 25.0) as f32
        } else {
            rng.range(0.02, 0.2) as f32
        };
        let outside = Outside {
            zenith: scale(rgb_linear([0.35, 0.55, 0.95]), sky_b),
            horizon: scale(rgb_linear([0.85, 0.9, 1.0]), sky_b),
            ground: scale(pick_colour(&mut rng, 3), sky_b * 0.25),
            skyline: scale(
                rgb_linear(if rng.uniform() < 0.5 {
                    [0.2, 0.35, 0.18]
                } else {
                    [0.45, 0.45, 0.5]
                }),
                sky_b * 0.3,
            ),
            skyline_height: rng.range(0.0, 0.25) as f32,
            seed: rng.next_u64(),
        };
        let mut room = Room {
            min,
            max,
            floor,
            wall,
            ceiling,
            skirting,
            decals: Vec::new(),
            blocks: Vec::new(),
            lights: Vec::new(),
            lamps: Vec::new(),
            outside,
            ambient: [0.0; 3],
        };
        room.place_decals(&mut rng, day);
        room.place_furniture(&mut rng, hall);
        room.place_lamps(&mut rng, day);
        room
    }

    /// Length of wall `w` along its `u` axis and the `u` of its start.
    fn wall_span(&self, w: usize) -> (f64, f64) {
        if w < 2 {
            (self.min.y, self.max.y)
        } else {
            (self.min.x, self.max.x)
        }
    }

    fn height(&self) -> f64 {
        self.max.z - self.min.z
    }

    fn place_decals(&mut self, rng: &mut SimRng, day: bool) {
        let height = self.height();
        let (n_win, n_door, n_pic) = (
            (rng.uniform() * if day { 5.0 } else { 3.0 }) as usize,
            (rng.uniform() * 3.0) as usize,
            (rng.uniform() * 5.0) as usize,
        );
        let frame_white = rgb_linear([0.88, 0.88, 0.86]);
        let kinds = std::iter::repeat_n(0, n_win)
            .chain(std::iter::repeat_n(1, n_door))
            .chain(std::iter::repeat_n(2, n_pic));
        for kind in kinds {
            for _ in 0..20 {
                let wall = (rng.uniform() * 4.0) as usize % 4;
                let (a, b) = self.wall_span(wall);
                let (width, h0, h1) = match kind {
                    0 => {
                        let h0 = rng.range(0.3, 1.1);
                        (
                            rng.range(0.6, 2.8),
                            h0,
                            (h0 + rng.range(1.0, 2.2)).min(height - 0.15),
                        )
                    }
                    1 => (
                        rng.range(0.75, 1.0),
                        0.0,
                        rng.range(1.95, 2.2).min(height - 0.1),
                    ),
                    _ => {
                        let h0 = rng.range(1.0, 1.6);
                        (
                            rng.range(0.3, 1.4),
                            h0,
                            (h0 + rng.range(0.3, 1.0)).min(height - 0.1),
                        )
                    }
                };
                if b - a < width + 0.4 || h1 <= h0 + 0.2 {
                    continue;
                }
                let u0 = rng.range(a + 0.2, b - 0.2 - width);
                let u1 = u0 + width;
                let overlaps = self.decals.iter().any(|d| {
                    d.wall == wall
                        && d.u0 < u1 + 0.15
                        && u0 < d.u1 + 0.15
                        && d.h0 < h1 + 0.1
                        && h0 < d.h1 + 0.1
                });
                if overlaps {
                    continue;
                }
                let decal_kind = match kind {
                    0 => DecalKind::Window {
                        frame: if rng.uniform() < 0.6 {
                            frame_white
                        } else {
                            pick_colour(rng, 2)
                        },
                        bars_u: (rng.uniform() * 4.0) as u32,
                        bars_v: (rng.uniform() * 3.0) as u32,
                    },
                    1 => DecalKind::Door {
                        leaf: if rng.uniform() < 0.5 {
                            pick_colour(rng, 1)
                        } else {
                            pick_colour(rng, 0)
                        },
                        frame: if rng.uniform() < 0.6 {
                            frame_white
                        } else {
                            pick_colour(rng, 1)
                        },
                    },
                    _ => DecalKind::Picture {
                        frame: pick_colour(rng, 2),
                        a: pick_colour(rng, 2),
                        b: pick_colour(rng, 2),
                        split: rng.range(0.2, 0.8),
                    },
                };
                self.decals.push(Decal {
                    wall,
                    u0,
                    u1,
                    h0,
                    h1,
                    kind: decal_kind,
                });
                break;
            }
        }
    }

    fn place_furniture(&mut self, rng: &mut SimRng, hall: bool) {
        let n = 2 + (rng.uniform() * if hall { 14.0 } else { 9.0 }) as usize;
        let floor_z = self.min.z;
        for _ in 0..n {
            for _ in 0..20 {
                let kind = rng.uniform();
                let material = furniture_material(rng);
                let against_wall = kind < 0.55 || rng.uniform() < 0.3;
                let mut parts: Vec<(Vector3<f64>, Vector3<f64>, Option<Material>)> = Vec::new();
                // Local frame: x = depth (front at +x), y = width.
                let (depth, width) = if kind < 0.35 {
                    // cabinet, wardrobe or bookshelf
                    let (d, w, h) = (
                        rng.range(0.3, 0.65),
                        rng.range(0.5, 2.2),
                        rng.range(0.7, 2.3).min(self.height() - 0.05),
                    );
                    let front = (rng.uniform() < 0.5).then(|| Material {
                        pattern: Pattern::Shelves {
                            pitch: rng.range(0.28, 0.42),
                        },
                        alt: pick_colour(rng, 2),
                        ..material
                    });
                    parts.push((
                        Vector3::new(0.0, 0.0, h / 2.0),
                        Vector3::new(d / 2.0, w / 2.0, h / 2.0),
                        front,
                    ));
                    (d, w)
                } else if kind < 0.55 {
                    // sofa or bed: seat and backrest
                    let (d, w) = (rng.range(0.8, 2.0), rng.range(1.2, 2.4));
                    let seat = rng.range(0.35, 0.5);
                    let back = seat + rng.range(0.3, 0.6);
                    parts.push((
                        Vector3::new(0.0, 0.0, seat / 2.0),
                        Vector3::new(d / 2.0, w / 2.0, seat / 2.0),
                        None,
                    ));
                    parts.push((
                        Vector3::new(-d / 2.0 + 0.1, 0.0, back / 2.0),
                        Vector3::new(0.1, w / 2.0, back / 2.0),
                        None,
                    ));
                    (d, w)
                } else if kind < 0.8 {
                    // table: top and four legs
                    let (d, w) = (rng.range(0.6, 1.2), rng.range(0.6, 2.2));
                    let top = rng.range(0.7, 0.78);
                    let t = rng.range(0.025, 0.06);
                    let leg = rng.range(0.03, 0.07);
                    parts.push((
                        Vector3::new(0.0, 0.0, top - t / 2.0),
                        Vector3::new(d / 2.0, w / 2.0, t / 2.0),
                        None,
                    ));
                    for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                        parts.push((
                            Vector3::new(
                                sx * (d / 2.0 - leg),
                                sy * (w / 2.0 - leg),
                                (top - t) / 2.0,
                            ),
                            Vector3::new(leg / 2.0, leg / 2.0, (top - t) / 2.0),
                            None,
                        ));
                    }
                    (d, w)
                } else {
                    // crate or box, maybe stacked
                    let s = rng.range(0.25, 0.9);
                    let h = rng.range(0.25, 0.9);
                    parts.push((
                        Vector3::new(0.0, 0.0, h / 2.0),
                        Vector3::new(s / 2.0, s / 2.0 * rng.range(0.7, 1.4), h / 2.0),
                        None,
                    ));
                    if rng.uniform() < 0.3 {
                        let s2 = s * rng.range(0.5, 0.9);
                        parts.push((
                            Vector3::new(0.0, 0.0, h + s2 / 2.0),
                            Vector3::new(s2 / 2.0, s2 / 2.0, s2 / 2.0),
                            None,
                        ));
                    }
                    (s, s)
                };
                let (centre, yaw) = if against_wall {
                    let wall = (rng.uniform() * 4.0) as usize % 4;
                    let (a, b) = self.wall_span(wall);
                    if b - a < width + 0.2 {
                        continue;
                    }
                    let u = rng.range(a + width / 2.0 + 0.05, b - width / 2.0 - 0.05);
                    let gap = 0.02;
                    // Front faces into the room.
                    match wall {
                        0 => (Vector3::new(self.min.x + depth / 2.0 + gap, u, 0.0), 0.0),
                        1 => (
                            Vector3::new(self.max.x - depth / 2.0 - gap, u, 0.0),
                            std::f64::consts::PI,
                        ),
                        2 => (
                            Vector3::new(u, self.min.y + depth / 2.0 + gap, 0.0),
                            std::f64::consts::FRAC_PI_2,
                        ),
                        _ => (
                            Vector3::new(u, self.max.y - depth / 2.0 - gap, 0.0),
                            -std::f64::consts::FRAC_PI_2,
                        ),
                    }
                } else {
                    let r = 0.5 * (depth * depth + width * width).sqrt();
                    if self.max.x - self.min.x < 2.0 * r + 0.2
                        || self.max.y - self.min.y < 2.0 * r + 0.2
                    {
                        continue;
                    }
                    let yaw = if rng.uniform() < 0.6 {
                        (rng.uniform() * 4.0).floor() * std::f64::consts::FRAC_PI_2
                    } else {
                        rng.range(-std::f64::consts::PI, std::f64::consts::PI)
                    };
                    (
                        Vector3::new(
                            rng.range(self.min.x + r + 0.1, self.max.x - r - 0.1),
                            rng.range(self.min.y + r + 0.1, self.max.y - r - 0.1),
                            0.0,
                        ),
                        yaw,
                    )
                };
                let (sin, cos) = yaw.sin_cos();
                let blocks: Vec<Block> = parts
                    .into_iter()
                    .map(|(offset, half, front)| {
                        let rot = Block {
                            centre: Vector3::zeros(),
                            half,
                            cos,
                            sin,
                            material,
                            front,
                        };
                        let world = rot.world_of(&offset);
                        Block {
                            centre: Vector3::new(
                                centre.x + world.x,
                                centre.y + world.y,
                                floor_z + offset.z,
                            ),
                            ..rot
                        }
                    })
                    .collect();
                // Keep the camera (on its tripod) clear of every piece by 0.6 m, and pieces
                // apart from each other's footprint centres.
                let origin = Vector3::zeros();
                let camera_clear = blocks.iter().all(|b| b.footprint_distance(&origin) > 0.6);
                let apart = self.blocks.iter().all(|o| {
                    blocks
                        .iter()
                        .all(|b| o.footprint_distance(&b.centre) > 0.05 + b.half.x.min(b.half.y))
                });
                if camera_clear && apart {
                    self.blocks.extend(blocks);
                    break;
                }
            }
        }
    }

    fn place_lamps(&mut self, rng: &mut SimRng, day: bool) {
        let (sx, sy) = (self.max.x - self.min.x, self.max.y - self.min.y);
        let (nx, ny) = (
            ((sx / rng.range(2.0, 4.5)).round() as usize).clamp(1, 5),
            ((sy / rng.range(2.0, 4.5)).round() as usize).clamp(1, 5),
        );
        let lamps_on = !day || rng.uniform() < 0.6;
        let disc = rng.uniform() < 0.5;
        let warm = rng.range(0.0, 0.25) as f32;
        let tint = [1.0, 1.0 - 0.3 * warm, 1.0 - 0.7 * warm];
        let (rx, ry) = if disc {
            let r = rng.range(0.08, 0.3);
            (r, r)
        } else {
            (rng.range(0.1, 0.35), rng.range(0.3, 0.7))
        };
        let glow = if lamps_on {
            rng.range(20.0, 80.0) as f32
        } else {
            0.6
        };
        let power_each = rng.range(1.5, 4.0) as f32 * (self.height() as f32 / 2.8).powi(2);
        for i in 0..nx {
            for j in 0..ny {
                let x = self.min.x + sx * (i as f64 + 0.5) / nx as f64;
                let y = self.min.y + sy * (j as f64 + 0.5) / ny as f64;
                self.lamps.push(Lamp {
                    x,
                    y,
                    rx,
                    ry,
                    disc,
                    emission: scale(tint, glow),
                });
                if lamps_on {
                    self.lights.push(Light {
                        pos: Vector3::new(x, y, self.max.z - 0.05),
                        power: scale(tint, power_each),
                    });
                }
            }
        }
        // Daylight through each window, from a point a little inside the room.
        let sky = self.outside.horizon;
        let mut ambient = [0.0f32; 3];
        for d in &self.decals {
            if let DecalKind::Window { .. } = d.kind {
                let uc = 0.5 * (d.u0 + d.u1);
                let hc = self.min.z + 0.5 * (d.h0 + d.h1);
                let area = ((d.u1 - d.u0) * (d.h1 - d.h0)) as f32;
                let inset = 0.4;
                let pos = match d.wall {
                    0 => Vector3::new(self.min.x + inset, uc, hc),
                    1 => Vector3::new(self.max.x - inset, uc, hc),
                    2 => Vector3::new(uc, self.min.y + inset, hc),
                    _ => Vector3::new(uc, self.max.y - inset, hc),
                };
                self.lights.push(Light {
                    pos,
                    power: scale(sky, 0.05 * area),
                });
                ambient = add(ambient, scale(sky, 0.004 * area));
            }
        }
        let lamp_ambient = if lamps_on {
            scale(
                tint,
                0.04 * power_each * (nx * ny) as f32 / (sx * sy) as f32 * 4.0,
            )
        } else {
            [0.0; 3]
        };
        self.ambient = add(add(ambient, lamp_ambient), [0.01, 0.01, 0.01]);
    }

    /// The first surface a ray from the camera in direction `d` meets, its distance, and the
    /// hit block with its local face, if furniture.
    fn trace(&self, d: &Vector3<f64>) -> (Surface, f64, Option<(usize, usize, f64)>) {
        let mut best = (Surface::Floor, f64::INFINITY, None);
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                continue;
            }
            let (t, s) = if d[k] > 0.0 {
                (
                    self.max[k] / d[k],
                    match k {
                        0 => Surface::Wall(1),
                        1 => Surface::Wall(3),
                        _ => Surface::Ceiling,
                    },
                )
            } else {
                (
                    self.min[k] / d[k],
                    match k {
                        0 => Surface::Wall(0),
                        1 => Surface::Wall(2),
                        _ => Surface::Floor,
                    },
                )
            };
            if t < best.1 {
                best = (s, t, None);
            }
        }
        let origin = Vector3::zeros();
        for (i, b) in self.blocks.iter().enumerate() {
            if let Some((t, axis, sign)) = b.hit(&origin, d)
                && t < best.1
            {
                best = (Surface::Furniture, t, Some((i, axis, sign)));
            }
        }
        best
    }

    /// The surface seen in direction `d` (unit) from the camera.
    pub fn surface(&self, d: &Vector3<f64>) -> Surface {
        self.trace(d).0
    }

    fn shadowed(&self, p: &Vector3<f64>, light: &Vector3<f64>) -> bool {
        let d = light - p;
        self.blocks.iter().any(|b| {
            b.hit(p, &d)
                .is_some_and(|(t, _, _)| t > 1e-4 && t < 1.0 - 1e-4)
        })
    }

    /// Linear radiance seen in direction `d` (unit).
    pub fn radiance(&self, d: &Vector3<f64>) -> Rgb {
        let (surface, t, block) = self.trace(d);
        let p = d * t;
        let h = p.z - self.min.z;
        let (albedo, normal) = match surface {
            Surface::Floor => (self.floor.albedo(p.x, p.y), Vector3::z()),
            Surface::Ceiling => {
                for l in &self.lamps {
                    let (dx, dy) = (p.x - l.x, p.y - l.y);
                    let inside = if l.disc {
                        dx * dx + dy * dy < l.rx * l.rx
                    } else {
                        dx.abs() < l.rx && dy.abs() < l.ry
                    };
                    if inside {
                        return l.emission;
                    }
                }
                (self.ceiling.albedo(p.x, p.y), -Vector3::z())
            }
            Surface::Wall(w) => {
                let u = if w < 2 { p.y } else { p.x };
                let normal = match w {
                    0 => Vector3::x(),
                    1 => -Vector3::x(),
                    2 => Vector3::y(),
                    _ => -Vector3::y(),
                };
                let mut albedo = if h < self.skirting.0 {
                    self.skirting.1
                } else {
                    self.wall.albedo(u, h)
                };
                for dc in self.decals.iter().filter(|dc| dc.wall == w) {
                    if u < dc.u0 || u > dc.u1 || h < dc.h0 || h > dc.h1 {
                        continue;
                    }
                    let border = (u - dc.u0).min(dc.u1 - u).min(h - dc.h0).min(dc.h1 - h);
                    match dc.kind {
                        DecalKind::Window {
                            frame,
                            bars_u,
                            bars_v,
                        } => {
                            let fu = (u - dc.u0) / (dc.u1 - dc.u0) * (bars_u + 1) as f64;
                            let fv = (h - dc.h0) / (dc.h1 - dc.h0) * (bars_v + 1) as f64;
                            let near_bar = |f: f64, n: u32, len: f64| {
                                n > 0 && {
                                    let x = f.fract().min(1.0 - f.fract());
                                    (x * len / (n + 1) as f64) < 0.025
                                        && f > 0.5
                                        && f < n as f64 + 0.5
                                }
                            };
                            if border < 0.06
                                || near_bar(fu, bars_u, dc.u1 - dc.u0)
                                || near_bar(fv, bars_v, dc.h1 - dc.h0)
                            {
                                albedo = frame;
                            } else {
                                return self.outside.radiance(d);
                            }
                        }
                        DecalKind::Door { leaf, frame } => {
                            albedo = if border < 0.07 {
                                frame
                            } else if (u - (dc.u1 - 0.1)).abs() < 0.03 && (h - 1.05).abs() < 0.03 {
                                rgb_linear([0.6, 0.6, 0.55])
                            } else {
                                leaf
                            };
                        }
                        DecalKind::Picture { frame, a, b, split } => {
                            albedo = if border < 0.04 {
                                frame
                            } else if (h - dc.h0) / (dc.h1 - dc.h0) < split {
                                a
                            } else {
                                b
                            };
                        }
                    }
                }
                (albedo, normal)
            }
            Surface::Furniture => {
                let Some((i, axis, sign)) = block else {
                    return [0.0; 3];
                };
                let b = &self.blocks[i];
                let l = b.local_of(&(p - b.centre));
                let (u, v, hu, hv) = match axis {
                    0 => (l.y, l.z, b.half.y, b.half.z),
                    1 => (l.x, l.z, b.half.x, b.half.z),
                    _ => (l.x, l.y, b.half.x, b.half.y),
                };
                let mat = match (axis, b.front) {
                    (0, Some(front)) if sign > 0.0 => front,
                    _ => b.material,
                };
                let edge = (hu - u.abs()).min(hv - v.abs());
                let mut albedo = mat.albedo(u + hu, v + hv);
                if edge < 0.012 {
                    albedo = scale(albedo, 0.55);
                }
                let mut n = Vector3::zeros();
                n[axis] = sign;
                (albedo, b.world_of(&n))
            }
        };
        let p_off = p + normal * 1e-4;
        let mut irradiance = self.ambient;
        // Ambient occlusion: darker toward the room's edges and around the furniture's feet.
        let mut ao = 1.0f32;
        if surface != Surface::Furniture {
            let mut nearest = f64::INFINITY;
            for k in 0..3 {
                for bound in [self.min[k], self.max[k]] {
                    let dist = (p[k] - bound).abs();
                    if dist > 1e-3 {
                        nearest = nearest.min(dist);
                    }
                }
            }
            ao *= 1.0 - 0.4 * (-nearest / 0.3).exp() as f32;
        }
        if h < 0.3 {
            for b in &self.blocks {
                if b.centre.z - b.half.z < self.min.z + 0.01 {
                    let dist = b.footprint_distance(&p);
                    if dist > 1e-3 {
                        ao *= 1.0 - 0.5 * (-dist / 0.12).exp() as f32 * (1.0 - h as f32 / 0.3);
                    }
                }
            }
        }
        // The ceiling sees the light the floor and walls send back up (no lamp faces it).
        if surface == Surface::Ceiling {
            irradiance = scale(irradiance, 3.0);
        }
        irradiance = scale(irradiance, ao);
        for light in &self.lights {
            let to = light.pos - p_off;
            let dist2 = to.norm_squared().max(0.05);
            let cos = normal.dot(&to) / dist2.sqrt();
            if cos <= 0.0 || self.shadowed(&p_off, &light.pos) {
                continue;
            }
            irradiance = add(irradiance, scale(light.power, (cos / dist2) as f32));
        }
        mul(albedo, irradiance)
    }

    /// The room as an equirectangular panorama of `width` × `width / 2` pixels, 2 × 2 samples
    /// per pixel (the convention of [`crate::panorama`]: row 0 at the zenith, column 0 at
    /// longitude −π).
    pub fn render(&self, width: usize, name: String) -> Panorama {
        let height = width / 2;
        let rows: Vec<Vec<[f32; 3]>> = (0..height)
            .into_par_iter()
            .map(|r| {
                (0..width)
                    .map(|c| {
                        let mut acc = [0f32; 3];
                        for (sr, sc) in [(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)] {
                            let colat = (r as f64 + sr) / height as f64 * std::f64::consts::PI;
                            let lon = (c as f64 + sc) / width as f64 * std::f64::consts::TAU
                                - std::f64::consts::PI;
                            let d = Vector3::new(
                                colat.sin() * lon.cos(),
                                colat.sin() * lon.sin(),
                                colat.cos(),
                            );
                            acc = add(acc, self.radiance(&d));
                        }
                        scale(acc, 0.25).map(|x| if x.is_finite() { x.max(0.0) } else { 0.0 })
                    })
                    .collect()
            })
            .collect();
        Panorama {
            name,
            width,
            height,
            rgb: rows.into_iter().flatten().collect(),
            hdr: true,
        }
    }
}

/// Settings of [`write_rooms`].
#[derive(Clone, Copy, Debug)]
pub struct RoomSettings {
    /// Rooms to write (indices 0..count).
    pub count: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Panorama width in pixels (even, 64-8192); the height is half of it.
    pub width: usize,
}

/// The panorama tone-mapped to 8-bit sRGB the way `crate::render` exposes a frame (median
/// luminance to 0.18, a filmic shoulder), for looking at a room.
pub fn preview(pano: &Panorama) -> image::RgbImage {
    let exposure = 0.18 / pano.median_luminance().max(1e-6);
    let mut img = image::RgbImage::new(pano.width as u32, pano.height as u32);
    for (px, c) in img.pixels_mut().zip(&pano.rgb) {
        px.0 = c.map(|v| {
            let x = v * exposure;
            let toned = linear_to_srgb((x * (1.0 + x / 16.0)) / (1.0 + x));
            (toned.clamp(0.0, 1.0) * 255.0).round() as u8
        });
    }
    img
}

/// Writes rooms `0..count` of `seed` as `.hdr` panoramas into `out` (created if missing),
/// each atomically; an existing file of the same name is kept (resumable). With `preview_dir`
/// each room's [`preview`] is written there as `<name>.png` too (not into `out`, where it would
/// count as another panorama). Returns the paths of the panoramas.
pub fn write_rooms(
    out: &Path,
    settings: &RoomSettings,
    preview_dir: Option<&Path>,
    mut progress: impl FnMut(usize, &Path),
) -> Result<Vec<PathBuf>, ProceduralSceneError> {
    if settings.count == 0 {
        return Err(ProceduralSceneError::Settings("--count must be ≥ 1".into()));
    }
    if !settings.width.is_multiple_of(2) || !(64..=8192).contains(&settings.width) {
        return Err(ProceduralSceneError::Settings(format!(
            "--width {}: expected an even number of pixels in 64..=8192",
            settings.width
        )));
    }
    for dir in std::iter::once(out).chain(preview_dir) {
        std::fs::create_dir_all(dir).map_err(|source| ProceduralSceneError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let mut paths = Vec::with_capacity(settings.count);
    for i in 0..settings.count {
        let name = room_name(settings.seed, i);
        let path = out.join(format!("{name}.hdr"));
        let png = preview_dir.map(|d| d.join(format!("{name}.png")));
        if !path.is_file() || png.as_ref().is_some_and(|p| !p.is_file()) {
            let pano = Room::generate(settings.seed, i).render(settings.width, name);
            write_hdr(&path, &pano)?;
            if let Some(png) = &png {
                let img = preview(&pano);
                write_atomic(png, |w| {
                    img.write_to(w, image::ImageFormat::Png)
                        .map_err(std::io::Error::other)
                })
                .map_err(|source| ProceduralSceneError::Io {
                    path: png.clone(),
                    source,
                })?;
            }
        }
        progress(i, &path);
        paths.push(path);
    }
    Ok(paths)
}

fn write_hdr(path: &Path, pano: &Panorama) -> Result<(), ProceduralSceneError> {
    let pixels: Vec<image::Rgb<f32>> = pano.rgb.iter().map(|&p| image::Rgb(p)).collect();
    write_atomic(path, |w| {
        image::codecs::hdr::HdrEncoder::new(w)
            .encode(&pixels, pano.width, pano.height)
            .map_err(std::io::Error::other)
    })
    .map_err(|source| ProceduralSceneError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(lon: f64, el: f64) -> Vector3<f64> {
        Vector3::new(el.cos() * lon.cos(), el.cos() * lon.sin(), el.sin())
    }

    #[test]
    fn floor_below_ceiling_above_walls_plumb() {
        for i in 0..24 {
            let room = Room::generate(3, i);
            assert_eq!(room.surface(&-Vector3::z()), Surface::Floor, "room {i}");
            let up = room.surface(&Vector3::z());
            assert!(
                up == Surface::Ceiling || up == Surface::Furniture,
                "room {i}: {up:?}"
            );
            // Plumb walls: a wall seen at some elevation is the same wall at every elevation
            // between the floor and ceiling edges along that longitude (no furniture in the way
            // means the surface changes only at the wall's top and bottom edges).
            for k in 0..16 {
                let lon = k as f64 / 16.0 * std::f64::consts::TAU;
                let mut seen = Vec::new();
                for e in -40..=40 {
                    let s = room.surface(&dir(lon, e as f64 / 40.0 * 1.5));
                    if seen.last() != Some(&s) {
                        seen.push(s);
                    }
                }
                let walls: Vec<_> = seen
                    .iter()
                    .filter(|s| matches!(s, Surface::Wall(_)))
                    .collect();
                assert!(
                    walls.windows(2).all(|w| w[0] == w[1]),
                    "room {i} lon {lon}: {seen:?}"
                );
            }
        }
    }

    #[test]
    fn rooms_are_reproducible_and_differ() {
        let a = Room::generate(7, 2).render(64, "a".into());
        let b = Room::generate(7, 2).render(64, "a".into());
        let c = Room::generate(7, 3).render(64, "c".into());
        assert_eq!(a.rgb, b.rgb);
        assert_ne!(a.rgb, c.rgb);
        assert!(a.rgb.iter().flatten().all(|x| x.is_finite() && *x >= 0.0));
        // Lit: the median is not black, and a room has contrast.
        let mut lum: Vec<f32> = a.rgb.iter().map(|p| p[0] + p[1] + p[2]).collect();
        lum.sort_by(f32::total_cmp);
        assert!(lum[lum.len() / 2] > 1e-3, "median {}", lum[lum.len() / 2]);
        assert!(lum[lum.len() * 9 / 10] > 1.5 * lum[lum.len() / 10]);
    }

    #[test]
    fn written_rooms_load_as_hdr_panoramas_with_their_own_scenes() {
        let tmp = tempfile::tempdir().unwrap();
        let settings = RoomSettings {
            count: 2,
            seed: 9,
            width: 128,
        };
        let mut seen = 0;
        let previews = tmp.path().join("previews");
        let paths = write_rooms(
            &tmp.path().join("rooms"),
            &settings,
            Some(&previews),
            |_, _| seen += 1,
        )
        .unwrap();
        assert_eq!(seen, 2);
        let a = Panorama::load(&paths[0]).unwrap();
        assert_eq!((a.width, a.height, a.hdr), (128, 64, true));
        assert_eq!(a.name, "procroom-s9-000");
        assert_ne!(
            crate::panorama::scene_of(&a.name),
            crate::panorama::scene_of("procroom-s9-001")
        );
        // Resumable: a second call keeps the files (same bytes).
        let before = std::fs::read(&paths[1]).unwrap();
        write_rooms(&tmp.path().join("rooms"), &settings, None, |_, _| {}).unwrap();
        assert_eq!(std::fs::read(&paths[1]).unwrap(), before);
        // No temporary files left behind; the previews are 8-bit images of the same size.
        assert_eq!(
            std::fs::read_dir(tmp.path().join("rooms")).unwrap().count(),
            2
        );
        let png = image::open(previews.join("procroom-s9-001.png")).unwrap();
        assert_eq!((png.width(), png.height()), (128, 64));
    }

    #[test]
    fn bad_settings_are_typed_errors() {
        let tmp = tempfile::tempdir().unwrap();
        for (count, width) in [(0, 128), (1, 127), (1, 32), (1, 9000)] {
            let s = RoomSettings {
                count,
                seed: 1,
                width,
            };
            assert!(matches!(
                write_rooms(tmp.path(), &s, None, |_, _| {}),
                Err(ProceduralSceneError::Settings(_))
            ));
        }
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    }
}

// m7 camera renderer: one compute invocation shades four horizontally adjacent pixels by ray
// casting the Mission 7 arena (a floor plane with procedural, footprint-filtered grid lines,
// robots and poles as vertical cylinders) and applies the sensor model. Rays come from a
// per-camera lookup table of undistorted normalised coordinates of the pixel centres, built on
// the CPU from the radial-tangential model (`camera::Intrinsics::undistort`), so the lens
// distortion in the picture is exactly the one the frame header publishes; sub-pixel rays
// (motion blur, anti-aliasing) step along the table's local differences.
//
// Frames: world ENU (z up, floor at z = 0), camera optical (x right, y down, z forward).
// Pixel centres are at integer coordinates (OpenCV).

struct Params {
    // Camera pose at the start and end of the exposure: columns of R (optical → world) and
    // the optical centre [m], world ENU.
    r0x: vec4<f32>, r0y: vec4<f32>, r0z: vec4<f32>, p0: vec4<f32>,
    r1x: vec4<f32>, r1y: vec4<f32>, r1z: vec4<f32>, p1: vec4<f32>,
    // width [px], height [px], pixel format (1 mono8, 2 rgb8), samples per pixel
    size: vec4<u32>,
    // LUT offset [entries], output offset [u32 words], truth offset [px] (0xffffffff: none),
    // number of culled robots
    offsets: vec4<u32>,
    // robot indices to test (the CPU's frustum cull), 16 at most
    cull: array<vec4<u32>, 4>,
    // exposure gain [-], vignetting strength [-], read noise sigma [DN], unused
    effects: vec4<f32>,
    // ambient irradiance [-], side-face factor [-], environment reflection [-], light intensity [-]
    light: vec4<f32>,
    // light grid spacing [m], ceiling height [m], lobe exponent [-], Fresnel F0 [-]
    lamps: vec4<f32>,
    // field size [m], grid spacing [m], line half-width [m], pad half-size [m]
    arena: vec4<f32>,
    // grid-node neighbourhood radius [m], floor-noise amplitude [-], unused, unused
    arena2: vec4<f32>,
    // read-noise seed of this frame, tile-mask offset [u32 words], unused ×2
    seeds: vec4<u32>,
    // per culled robot: its pixel bounding box (x0, y0, x1, y1), inclusive
    boxes: array<vec4<u32>, 16>,
};

struct Robot {
    // centre x, y [m] world ENU, body radius [m], body height (top plate) [m]
    body: vec4<f32>,
    // plate colour (linear RGB), plate radius [m] (0: no plate)
    plate: vec4<f32>,
    // pole radius [m], pole top height [m] (0: no pole), kind (1 target, 2 obstacle), robot id
    pole: vec4<f32>,
    // body colour (linear RGB), unused
    color: vec4<f32>,
};

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> robots: array<Robot>;
// Per pixel centre: undistorted normalised (x, y), angular size of the pixel [rad], vignetting.
@group(0) @binding(2) var<storage, read> lut: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> pixels: array<u32>;
@group(0) @binding(4) var<storage, read_write> depth_out: array<f32>;
@group(0) @binding(5) var<storage, read_write> id_out: array<u32>;
// Per 16 × 16 pixel tile of each camera: which culled robots' screen boxes meet it.
@group(0) @binding(6) var<storage, read> tiles: array<u32>;

// Pipeline specialisations (the CPU picks them): several rays per pixel (motion blur,
// anti-aliasing), writing the truth buffers, colour output. Compiled out when false: an unused path still
// costs a CPU driver registers and time.
override MULTI_SAMPLE: bool = false;
override TRUTH: bool = false;
override RGB: bool = false;

// Object-id classes (id = class << 24 | index), as `render::id` on the CPU.
const ID_BACKGROUND: u32 = 0u;
const ID_FLOOR: u32 = 1u;
const ID_LINE: u32 = 2u;
const ID_NODE: u32 = 3u;
const ID_PAD: u32 = 4u;
const ID_TARGET: u32 = 5u;
const ID_PLATE: u32 = 6u;
const ID_OBSTACLE: u32 = 7u;
const ID_POLE: u32 = 8u;

const FLOOR_ALBEDO: vec3<f32> = vec3<f32>(0.46, 0.37, 0.26);
const LINE_WHITE: vec3<f32> = vec3<f32>(0.86, 0.86, 0.84);
const LINE_RED: vec3<f32> = vec3<f32>(0.72, 0.05, 0.05);
const LINE_GREEN: vec3<f32> = vec3<f32>(0.05, 0.50, 0.12);
const PAD_ALBEDO: vec3<f32> = vec3<f32>(0.12, 0.13, 0.17);
const POLE_ALBEDO: vec3<f32> = vec3<f32>(0.88, 0.88, 0.86);
const WALLS: vec3<f32> = vec3<f32>(0.30, 0.30, 0.33);
const FAR: f32 = 1.0e30;

struct Hit {
    t: f32,
    // radiance before the sensor (linear RGB)
    radiance: vec3<f32>,
    id: u32,
};

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn unit(h: u32) -> f32 {
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

fn cell_hash(i: vec2<f32>, salt: u32) -> f32 {
    let a = bitcast<u32>(i32(i.x));
    let b = bitcast<u32>(i32(i.y));
    return unit(pcg(a ^ pcg(b ^ salt)));
}

// Smooth value noise in [0, 1].
fn value_noise(q: vec2<f32>, salt: u32) -> f32 {
    let i = floor(q);
    let f = q - i;
    let u = f * f * (3.0 - 2.0 * f);
    let a = cell_hash(i, salt);
    let b = cell_hash(i + vec2<f32>(1.0, 0.0), salt);
    let c = cell_hash(i + vec2<f32>(0.0, 1.0), salt);
    let d = cell_hash(i + vec2<f32>(1.0, 1.0), salt);
    return mix(mix(a, b, u.x), mix(c, d, u.x), u.y);
}

// Length of [lines] ∩ [0, x] for lines of half-width hw centred on multiples of s [m].
fn line_integral(x: f32, s: f32, hw: f32) -> f32 {
    let q = x / s + hw / s;
    let k = floor(q);
    return s * (k * (2.0 * hw / s) + min(q - k, 2.0 * hw / s));
}

// Fraction of [a, b] covered by the grid lines whose centres lie in [lo, hi].
fn grid_coverage(a: f32, b: f32, s: f32, hw: f32, lo: f32, hi: f32) -> f32 {
    let l = lo - 0.5 * s;
    let h = hi + 0.5 * s;
    let ac = clamp(a, l, h);
    let bc = clamp(b, l, h);
    return (line_integral(bc, s, hw) - line_integral(ac, s, hw)) / (b - a);
}

// Fraction of [a, b] covered by the single line [c − hw, c + hw].
fn single_coverage(a: f32, b: f32, c: f32, hw: f32) -> f32 {
    return max(min(b, c + hw) - max(a, c - hw), 0.0) / (b - a);
}

// Whether a floor point lies on the square start pad at the field's centre.
fn on_pad(p: vec2<f32>) -> bool {
    let d = abs(p - vec2<f32>(0.5 * P.arena.x));
    return d.x <= P.arena.w && d.y <= P.arena.w;
}

// Floor albedo at p, box-filtered over the pixel's footprint (extent e along x and y) [m].
fn floor_albedo(p: vec2<f32>, e: vec2<f32>) -> vec3<f32> {
    let size = P.arena.x;
    let s = P.arena.y;
    let hw = P.arena.z;
    if (on_pad(p)) {
        return PAD_ALBEDO;
    }
    // Mild texture: fine grain (2 cm, faded out as the footprint grows) and broad blotches.
    let fine = (cell_hash(floor(p / 0.02), 17u) - 0.5) * clamp(1.0 - max(e.x, e.y) / 0.02, 0.0, 1.0);
    let broad = value_noise(p / 0.6, 91u) - 0.5;
    let amp = P.arena2.y;
    var col = FLOOR_ALBEDO * (1.0 + amp * (fine + 1.5 * broad));
    let ex = max(e.x, 1.0e-5);
    let ey = max(e.y, 1.0e-5);
    let x0 = p.x - 0.5 * ex;
    let x1 = p.x + 0.5 * ex;
    let y0 = p.y - 0.5 * ey;
    let y1 = p.y + 0.5 * ey;
    let in_x = p.x >= -hw && p.x <= size + hw;
    let in_y = p.y >= -hw && p.y <= size + hw;
    var cx = 0.0;
    var cy = 0.0;
    var cr = 0.0;
    var cg = 0.0;
    if (in_y) {
        cx = grid_coverage(x0, x1, s, hw, 0.0, size);
    }
    if (in_x) {
        cy = grid_coverage(y0, y1, s, hw, 0.0, size);
        cr = single_coverage(y0, y1, 0.0, hw);
        cg = single_coverage(y0, y1, size, hw);
    }
    if (cy > 0.0) {
        let white = max(cy - cr - cg, 0.0);
        let line = (LINE_WHITE * white + LINE_RED * cr + LINE_GREEN * cg) / max(cy, 1.0e-6);
        col = mix(col, line, clamp(cy, 0.0, 1.0));
    }
    col = mix(col, LINE_WHITE, clamp(cx, 0.0, 1.0));
    return col;
}

fn floor_id(p: vec2<f32>) -> u32 {
    let size = P.arena.x;
    let s = P.arena.y;
    let hw = P.arena.z;
    if (on_pad(p)) {
        return ID_PAD << 24u;
    }
    let n = round(p / s);
    let nmax = round(size / s);
    if (all(n >= vec2<f32>(0.0)) && all(n <= vec2<f32>(nmax)) && length(p - n * s) <= P.arena2.x) {
        return (ID_NODE << 24u) | (u32(n.x) + u32(n.y) * (u32(nmax) + 1u));
    }
    let in_x = p.x >= -hw && p.x <= size + hw;
    let in_y = p.y >= -hw && p.y <= size + hw;
    let d = abs(p - n * s);
    if ((in_y && d.x <= hw && n.x >= 0.0 && n.x <= nmax) || (in_x && d.y <= hw && n.y >= 0.0 && n.y <= nmax)) {
        return ID_LINE << 24u;
    }
    return ID_FLOOR << 24u;
}

// Specular glare from the ceiling lights and the walls mirrored by the floor, seen along dir.
fn glare(p: vec3<f32>, dir: vec3<f32>) -> f32 {
    let r = vec3<f32>(dir.x, dir.y, -dir.z);
    let cos_i = clamp(-dir.z, 0.0, 1.0);
    let f0 = P.lamps.w;
    let m = 1.0 - cos_i;
    let m2 = m * m;
    let fresnel = f0 + (1.0 - f0) * m2 * m2 * m;
    let spacing = P.lamps.x;
    let height = P.lamps.y;
    // The reflected ray meets the ceiling at q; the nearest lamp of the grid is the one that
    // can shine along it (the lobe is narrow against the spacing).
    let q = p + r * ((height - p.z) / max(r.z, 1.0e-4));
    let off = 0.5 * spacing;
    let hall_lo = -10.0;
    let hall_hi = P.arena.x + 10.0;
    let l = clamp(round((q.xy - off) / spacing) * spacing + off, vec2<f32>(hall_lo + off), vec2<f32>(hall_hi - off));
    let v = normalize(vec3<f32>(l, height) - p);
    // Lobe 1 / (1 + k (1 − cos))², k = 0.598 n: the half maximum of cosⁿ, without pow.
    let k = 0.598 * P.lamps.z;
    let lobe = 1.0 / (1.0 + k * max(1.0 - dot(r, v), 0.0));
    return fresnel * (P.light.z + P.light.w * lobe * lobe);
}

// Vertical cylinder x² + y² = r² (relative to its axis), z in [z0, z1]: side and top cap.
// Returns (t, kind): kind 0 none, 1 side, 2 top.
fn cylinder(o: vec3<f32>, d: vec3<f32>, c: vec2<f32>, r: f32, z0: f32, z1: f32, t_max: f32) -> vec2<f32> {
    let oc = o.xy - c;
    let a = dot(d.xy, d.xy);
    let b = dot(oc, d.xy);
    let cc = dot(oc, oc) - r * r;
    var best = vec2<f32>(t_max, 0.0);
    if (a > 1.0e-12) {
        let disc = b * b - a * cc;
        if (disc >= 0.0) {
            let t = (-b - sqrt(disc)) / a;
            if (t > 0.0 && t < best.x) {
                let z = o.z + t * d.z;
                if (z >= z0 && z <= z1) {
                    best = vec2<f32>(t, 1.0);
                }
            }
        }
    }
    if (d.z < 0.0 && o.z > z1) {
        let t = (z1 - o.z) / d.z;
        if (t > 0.0 && t < best.x) {
            let q = oc + t * d.xy;
            if (dot(q, q) <= r * r) {
                best = vec2<f32>(t, 2.0);
            }
        }
    }
    return best;
}

// Casts one ray; `alpha` is the pixel's angular size (for the floor footprint), `px` the pixel
// (for the robots' screen boxes).
fn trace(o: vec3<f32>, d: vec3<f32>, alpha: f32, truth: bool, px: vec2<u32>, tile_mask: u32) -> Hit {
    var hit: Hit;
    hit.t = FAR;
    hit.radiance = WALLS;
    hit.id = ID_BACKGROUND << 24u;
    let ambient = P.light.x;
    let side = P.light.y;
    var floor_t = FAR;
    if (d.z < -1.0e-7 && o.z > 0.0) {
        floor_t = -o.z / d.z;
    }
    hit.t = floor_t;
    var what = 0u; // 0 floor or background, else robot slot + 1
    var part = 0.0;
    // Only the robots whose screen box meets this pixel's 16 × 16 tile (bit i: culled robot i).
    var mask = tile_mask;
    while (mask != 0u) {
        let i = firstTrailingBit(mask);
        mask &= mask - 1u;
        let bb = P.boxes[i];
        if (any(px < bb.xy) || any(px > bb.zw)) {
            continue;
        }
        let idx = P.cull[i / 4u][i % 4u];
        let rb = robots[idx];
        let body = cylinder(o, d, rb.body.xy, rb.body.z, 0.0, rb.body.w, hit.t);
        if (body.y > 0.0) {
            hit.t = body.x;
            what = idx + 1u;
            part = body.y;
        }
        if (rb.pole.y > 0.0) {
            let pole = cylinder(o, d, rb.body.xy, rb.pole.x, rb.body.w, rb.pole.y, hit.t);
            if (pole.y > 0.0) {
                hit.t = pole.x;
                what = idx + 1u;
                part = pole.y + 2.0;
            }
        }
    }
    if (what == 0u) {
        if (floor_t < FAR) {
            let p = o + floor_t * d;
            // The pixel's footprint on the floor: alpha·t across the view, alpha·t / cos(incidence)
            // along it; its extents along x and y.
            let across = alpha * floor_t;
            let along = across / max(-d.z, 0.02);
            let hl = length(d.xy);
            var hd = vec2<f32>(1.0, 0.0);
            if (hl > 1.0e-6) { hd = d.xy / hl; }
            var e = sqrt(vec2<f32>(across * across * hd.y * hd.y + along * along * hd.x * hd.x,
                across * across * hd.x * hd.x + along * along * hd.y * hd.y));
            e = min(e, vec2<f32>(4.0 * P.arena.y));
            hit.radiance = floor_albedo(p.xy, e) * ambient + vec3<f32>(glare(p, d));
            if (truth) { hit.id = floor_id(p.xy); }
        }
        return hit;
    }
    let rb = robots[what - 1u];
    let p = o + hit.t * d;
    let kind = u32(rb.pole.z);
    let rid = u32(rb.pole.w);
    if (part >= 3.0) {
        // Pole: side (3) or its top (4).
        var e = ambient;
        if (part < 3.5) { e = ambient * side; }
        hit.radiance = POLE_ALBEDO * e;
        hit.id = (ID_POLE << 24u) | rid;
        return hit;
    }
    var body_id = ID_TARGET;
    if (kind == 2u) { body_id = ID_OBSTACLE; }
    if (part < 1.5) {
        // Body side: lit less by the ceiling, darker toward the floor.
        let shade = 0.75 + 0.25 * clamp(p.z / max(rb.body.w, 1.0e-3), 0.0, 1.0);
        hit.radiance = rb.color.xyz * ambient * side * shade;
        hit.id = (body_id << 24u) | rid;
        return hit;
    }
    let q = p.xy - rb.body.xy;
    if (rb.plate.w > 0.0 && dot(q, q) <= rb.plate.w * rb.plate.w) {
        hit.radiance = rb.plate.xyz * ambient;
        hit.id = (ID_PLATE << 24u) | rid;
    } else {
        hit.radiance = rb.color.xyz * ambient;
        hit.id = (body_id << 24u) | rid;
    }
    return hit;
}

fn world_dir(rx: vec3<f32>, ry: vec3<f32>, rz: vec3<f32>, n: vec2<f32>) -> vec3<f32> {
    return normalize(rx * n.x + ry * n.y + rz);
}

struct Shaded {
    value: vec3<f32>,
    depth: f32,
    id: u32,
};

fn shade(x: u32, y: u32, truth: bool, tile_mask: u32) -> Shaded {
    let w = P.size.x;
    let h = P.size.y;
    let c = lut[P.offsets.x + y * w + x];
    let samples = max(P.size.w, 1u);
    var acc = vec3<f32>(0.0);
    var out: Shaded;
    out.depth = bitcast<f32>(0x7f800000u); // +inf: nothing hit
    out.id = 0u;
    if (!MULTI_SAMPLE) {
        let d = world_dir(P.r0x.xyz, P.r0y.xyz, P.r0z.xyz, c.xy);
        let hit = trace(P.p0.xyz, d, c.z, truth, vec2<u32>(x, y), tile_mask);
        acc = hit.radiance;
        if (hit.t < FAR) { out.depth = hit.t / length(vec3<f32>(c.xy, 1.0)); }
        out.id = hit.id;
    } else {
        // Sub-pixel offsets from the neighbouring centres (the LUT's local Jacobian).
        var du = vec2<f32>(0.0);
        var dv = vec2<f32>(0.0);
        if (x + 1u < w) { du = lut[P.offsets.x + y * w + x + 1u].xy - c.xy; } else { du = c.xy - lut[P.offsets.x + y * w + x - 1u].xy; }
        if (y + 1u < h) { dv = lut[P.offsets.x + (y + 1u) * w + x].xy - c.xy; } else { dv = c.xy - lut[P.offsets.x + (y - 1u) * w + x].xy; }
        for (var s = 0u; s < samples; s++) {
            // R2 low-discrepancy sub-pixel positions; stratified times inside the exposure.
            let fs = f32(s);
            let a = fract(vec2<f32>(0.5) + fs * vec2<f32>(0.7548776662, 0.5698402910)) - vec2<f32>(0.5);
            let tau = (fs + 0.5) / f32(samples);
            let n = c.xy + a.x * du + a.y * dv;
            let rx = normalize(mix(P.r0x.xyz, P.r1x.xyz, tau));
            let ry = normalize(mix(P.r0y.xyz, P.r1y.xyz, tau));
            let rz = normalize(mix(P.r0z.xyz, P.r1z.xyz, tau));
            let o = mix(P.p0.xyz, P.p1.xyz, tau);
            let hit = trace(o, world_dir(rx, ry, rz, n), c.z, truth && s == 0u, vec2<u32>(x, y), tile_mask);
            acc += hit.radiance;
        }
        acc = acc / f32(samples);
        if (truth) {
            // Truth at the pixel centre, mid-exposure.
            let rx = normalize(P.r0x.xyz + P.r1x.xyz);
            let ry = normalize(P.r0y.xyz + P.r1y.xyz);
            let rz = normalize(P.r0z.xyz + P.r1z.xyz);
            let hit = trace(0.5 * (P.p0.xyz + P.p1.xyz), world_dir(rx, ry, rz, c.xy), c.z, true, vec2<u32>(x, y), tile_mask);
            if (hit.t < FAR) { out.depth = hit.t / length(vec3<f32>(c.xy, 1.0)); }
            out.id = hit.id;
        }
    }
    out.value = acc * (P.effects.x * c.w);
    return out;
}

// Sensor response: gamma 1/2 (DN = 255 √radiance), plus read noise [DN]: an Irwin–Hall sum
// of four uniform bytes of one hash of the pixel and the frame, scaled to unit variance
// (a Gaussian to within its ±3.46 σ tails).
fn encode(v: f32, i: u32) -> u32 {
    let h = pcg(i ^ P.seeds.x);
    let sum = f32(h & 0xffu) + f32((h >> 8u) & 0xffu) + f32((h >> 16u) & 0xffu) + f32(h >> 24u);
    let g = (sum - 510.0) * (1.7320508 / 255.0);
    let dn = 255.0 * sqrt(clamp(v, 0.0, 1.0)) + P.effects.z * g;
    return u32(clamp(dn + 0.5, 0.0, 255.0));
}

fn mono(s: Shaded, i: u32) -> u32 {
    return encode(dot(s.value, vec3<f32>(0.299, 0.587, 0.114)), i);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = P.size.x;
    let h = P.size.y;
    let x0 = gid.x * 4u;
    let y = gid.y;
    if (x0 >= w || y >= h) {
        return;
    }
    let truth = TRUTH;
    let rgb = RGB;
    // The four pixels share one 16 × 16 tile (x0 is a multiple of 4).
    let tile_mask = tiles[P.seeds.y + (y / 16u) * ((w + 15u) / 16u) + x0 / 16u];
    let px0 = y * w + x0;
    // Packed bytes of the four pixels (no private array: those are slow on CPU drivers).
    var w0 = 0u;
    var w1 = 0u;
    var w2 = 0u;
    for (var k = 0u; k < 4u; k++) {
        let px = px0 + k;
        let s = shade(x0 + k, y, truth, tile_mask);
        if (truth) {
            depth_out[P.offsets.z + px] = s.depth;
            id_out[P.offsets.z + px] = s.id;
        }
        if (rgb) {
            for (var c = 0u; c < 3u; c++) {
                let b = 3u * k + c;
                let v = encode(s.value[c], 3u * px0 + b) << (8u * (b % 4u));
                if (b < 4u) { w0 |= v; } else if (b < 8u) { w1 |= v; } else { w2 |= v; }
            }
        } else {
            w0 |= mono(s, px) << (8u * k);
        }
    }
    if (rgb) {
        let base = P.offsets.y + 3u * px0 / 4u;
        pixels[base] = w0;
        pixels[base + 1u] = w1;
        pixels[base + 2u] = w2;
    } else {
        pixels[P.offsets.y + px0 / 4u] = w0;
    }
}

// m7 camera renderer: one compute invocation shades four horizontally adjacent pixels by ray
// casting the Mission 7 arena (a floor plane with procedural, footprint-filtered grid lines,
// robots and poles as vertical cylinders) and applies the sensor model; one workgroup is one
// 16 × 16 pixel tile. Each pixel's ray inverts the radial-tangential model of the frame header
// (a fitted polynomial guess and two Newton steps, `lens.rs`, which checks the result against
// `camera::Intrinsics::undistort` at every pixel): read from a texture of the rays `lens.rs`
// computes on the CPU, and computed here by `lens_ray` for sub-pixel rays (motion blur,
// anti-aliasing), which step along the inverse's Jacobian. So the lens distortion in the
// picture is exactly the one the header publishes.
//
// Written for CPU drivers as much as for GPUs: on lavapipe every storage-buffer read is a
// scalar loop over the SIMD lanes and both sides of every branch run, so the shader reads
// uniforms (camera, culled robots, tile masks) and one texel per pixel, and uses selects
// rather than branches.
//
// Frames: world ENU (z up, floor at z = 0), camera optical (x right, y down, z forward).
// Pixel centres are at integer coordinates (OpenCV).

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

struct Params {
    // Camera pose at the start and end of the exposure: columns of R (optical → world) and
    // the optical centre [m], world ENU.
    r0x: vec4<f32>, r0y: vec4<f32>, r0z: vec4<f32>, p0: vec4<f32>,
    r1x: vec4<f32>, r1y: vec4<f32>, r1z: vec4<f32>, p1: vec4<f32>,
    // width [px], height [px], pixel format (1 mono8, 2 rgb8), samples per pixel
    size: vec4<u32>,
    // first row in the ray texture, output offset [u32 words], truth offset [px] (0xffffffff: none),
    // number of culled robots
    offsets: vec4<u32>,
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
    // fx, fy, cx, cy [px]
    intrinsics: vec4<f32>,
    // k1, k2, p1, p2 [-]
    distortion: vec4<f32>,
    // k3 [-], vignetting strength [-], unused ×2
    distortion2: vec4<f32>,
    // the inverse's first guess: ru / rd = 1 + a1 rd² + a2 rd⁴ + a3 rd⁶ + a4 rd⁸ [-]
    inverse: vec4<f32>,
    // per culled robot: its pixel bounding box (x0, y0, x1, y1), inclusive
    boxes: array<vec4<u32>, 16>,
    // the culled robots
    robots: array<Robot, 16>,
};

// Per 16 × 16 pixel tile of this camera, row-major: bit i where culled robot i's screen box
// meets the tile.
struct Tiles {
    masks: array<vec4<u32>, 2048>,
};


@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<uniform> T: Tiles;
@group(0) @binding(2) var<storage, read_write> pixels: array<u32>;
@group(0) @binding(3) var<storage, read_write> depth_out: array<f32>;
@group(0) @binding(4) var<storage, read_write> id_out: array<u32>;
// Per pixel centre of every camera (this one's rows from P.offsets.x): undistorted normalised
// (x, y), angular size of the pixel [rad], vignetting; `lens_ray`, computed on the CPU.
@group(0) @binding(5) var rays: texture_2d<f32>;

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
// Branch-free (selects): a CPU driver runs both sides of every branch, and a variable
// assigned under a condition costs it far more than a select.
fn floor_albedo(p: vec2<f32>, e: vec2<f32>) -> vec3<f32> {
    let size = P.arena.x;
    let s = P.arena.y;
    let hw = P.arena.z;
    // Mild texture: fine grain (2 cm, faded out as the footprint grows) and broad blotches.
    let fine = (cell_hash(floor(p / 0.02), 17u) - 0.5) * clamp(1.0 - max(e.x, e.y) / 0.02, 0.0, 1.0);
    let broad = value_noise(p / 0.6, 91u) - 0.5;
    let amp = P.arena2.y;
    let base = FLOOR_ALBEDO * (1.0 + amp * (fine + 1.5 * broad));
    let ex = max(e.x, 1.0e-5);
    let ey = max(e.y, 1.0e-5);
    let x0 = p.x - 0.5 * ex;
    let x1 = p.x + 0.5 * ex;
    let y0 = p.y - 0.5 * ey;
    let y1 = p.y + 0.5 * ey;
    let in_x = p.x >= -hw && p.x <= size + hw;
    let in_y = p.y >= -hw && p.y <= size + hw;
    let cx = select(0.0, grid_coverage(x0, x1, s, hw, 0.0, size), in_y);
    let cy = select(0.0, grid_coverage(y0, y1, s, hw, 0.0, size), in_x);
    let cr = select(0.0, single_coverage(y0, y1, 0.0, hw), in_x);
    let cg = select(0.0, single_coverage(y0, y1, size, hw), in_x);
    let white = max(cy - cr - cg, 0.0);
    let line = (LINE_WHITE * white + LINE_RED * cr + LINE_GREEN * cg) / max(cy, 1.0e-6);
    let col = select(base, mix(base, line, clamp(cy, 0.0, 1.0)), cy > 0.0);
    return select(mix(col, LINE_WHITE, clamp(cx, 0.0, 1.0)), PAD_ALBEDO, on_pad(p));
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
// Returns (t, kind): kind 0 none, 1 side, 2 top; t_max when none. Branch-free.
fn cylinder(o: vec3<f32>, d: vec3<f32>, c: vec2<f32>, r: f32, z0: f32, z1: f32, t_max: f32) -> vec2<f32> {
    let oc = o.xy - c;
    let a = dot(d.xy, d.xy);
    let b = dot(oc, d.xy);
    let cc = dot(oc, oc) - r * r;
    let disc = b * b - a * cc;
    let ts = (-b - sqrt(max(disc, 0.0))) / a;
    let zs = o.z + ts * d.z;
    let side = a > 1.0e-12 && disc >= 0.0 && ts > 0.0 && ts < t_max && zs >= z0 && zs <= z1;
    let best = select(vec2<f32>(t_max, 0.0), vec2<f32>(ts, 1.0), side);
    let tt = (z1 - o.z) / d.z;
    let q = oc + tt * d.xy;
    let top = d.z < 0.0 && o.z > z1 && tt > 0.0 && tt < best.x && dot(q, q) <= r * r;
    return select(best, vec2<f32>(tt, 2.0), top);
}

// Casts one ray; `alpha` is the pixel's angular size (for the floor footprint), `px` the pixel
// (for the robots' screen boxes). Laid out for CPU drivers, which run every branch: selects
// instead of conditional assignments, the robot hit shaded right after the robot loop (so that
// the robot does not stay live through the floor's code), one exit.
fn trace(o: vec3<f32>, d: vec3<f32>, alpha: f32, truth: bool, px: vec2<u32>, tile_mask: u32) -> Hit {
    let ambient = P.light.x;
    let side = P.light.y;
    let floor_t = select(FAR, -o.z / d.z, d.z < -1.0e-7 && o.z > 0.0);
    var t = floor_t;
    var part = 0.0; // 0 floor or background; robot: 1 body side, 2 body top, 3 pole side, 4 pole top
    var rb: Robot;
    // Only the robots whose screen box meets this pixel's 16 × 16 tile (bit i: culled robot i).
    var mask = tile_mask;
    while (mask != 0u) {
        let i = firstTrailingBit(mask);
        mask &= mask - 1u;
        let bb = P.boxes[i];
        let inside = all(px >= bb.xy) && all(px <= bb.zw);
        let r = P.robots[i];
        let body = cylinder(o, d, r.body.xy, r.body.z, 0.0, r.body.w, t);
        let on_body = inside && body.y > 0.0;
        t = select(t, body.x, on_body);
        part = select(part, body.y, on_body);
        let pole = cylinder(o, d, r.body.xy, r.pole.x, r.body.w, r.pole.y, t);
        let on_pole = inside && r.pole.y > 0.0 && pole.y > 0.0;
        t = select(t, pole.x, on_pole);
        part = select(part, pole.y + 2.0, on_pole);
        let took = on_body || on_pole;
        rb.body = select(rb.body, r.body, took);
        rb.plate = select(rb.plate, r.plate, took);
        rb.pole = select(rb.pole, r.pole, took);
        rb.color = select(rb.color, r.color, took);
    }
    // A robot: body side lit less by the ceiling and darker toward the floor; the top its plate
    // or the body colour; the pole's side or its top.
    let pr = o + t * d;
    let rid = u32(rb.pole.w);
    let body_id = select(ID_TARGET, ID_OBSTACLE, rb.pole.z > 1.5);
    let qr = pr.xy - rb.body.xy;
    let on_plate = rb.plate.w > 0.0 && dot(qr, qr) <= rb.plate.w * rb.plate.w;
    let shade = 0.75 + 0.25 * clamp(pr.z / max(rb.body.w, 1.0e-3), 0.0, 1.0);
    let side_rad = rb.color.xyz * (ambient * side * shade);
    let top_rad = select(rb.color.xyz, rb.plate.xyz, on_plate) * ambient;
    let pole_rad = POLE_ALBEDO * select(ambient * side, ambient, part > 3.5);
    let robot_rad = select(select(side_rad, top_rad, part > 1.5), pole_rad, part > 2.5);
    let robot_class = select(select(body_id, select(body_id, ID_PLATE, on_plate), part > 1.5), ID_POLE, part > 2.5);
    // The floor: the pixel's footprint is alpha·t across the view, alpha·t / cos(incidence)
    // along it; its extents along x and y.
    let p = o + floor_t * d;
    let across = alpha * floor_t;
    let along = across / max(-d.z, 0.02);
    let hl = length(d.xy);
    let hd = select(vec2<f32>(1.0, 0.0), d.xy / hl, hl > 1.0e-6);
    let e = min(sqrt(vec2<f32>(across * across * hd.y * hd.y + along * along * hd.x * hd.x,
        across * across * hd.x * hd.x + along * along * hd.y * hd.y)), vec2<f32>(4.0 * P.arena.y));
    let floor_rad = floor_albedo(p.xy, e) * ambient + vec3<f32>(glare(p, d));
    let on_floor = floor_t < FAR;
    let robot = part > 0.5;
    var hit: Hit;
    hit.t = t;
    hit.radiance = select(select(WALLS, floor_rad, on_floor), robot_rad, robot);
    hit.id = ID_BACKGROUND << 24u;
    if (truth) {
        hit.id = select(select(ID_BACKGROUND << 24u, floor_id(p.xy), on_floor), (robot_class << 24u) | rid, robot);
    }
    return hit;
}

// The ray of pixel (x, y): the radial-tangential model inverted by a fitted polynomial guess
// and two Newton steps, as `lens::Lens::ray` on the CPU (which checks it against the
// f64 model at every pixel). Returns the undistorted normalised coordinates, their change per
// pixel along u and v, the pixel's angular size [rad] and the vignetting factor.
struct NewtonStep {
    // the improved guess
    q: vec2<f32>,
    // the Jacobian of the model at the guess before it: (a, b, d) of [[a, b], [b, d]]
    j: vec3<f32>,
};

// One Newton step on the radial-tangential model toward the distorted point td.
fn newton_step(q: vec2<f32>, td: vec2<f32>) -> NewtonStep {
    let k1 = P.distortion.x;
    let k2 = P.distortion.y;
    let p1 = P.distortion.z;
    let p2 = P.distortion.w;
    let k3 = P.distortion2.x;
    let x = q.x;
    let y = q.y;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let dr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
    let ex = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - td.x;
    let ey = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - td.y;
    let ja = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x;
    let jb = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
    let jd = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x;
    let det = ja * jd - jb * jb;
    var out: NewtonStep;
    out.q = q - vec2<f32>(jd * ex - jb * ey, ja * ey - jb * ex) / det;
    out.j = vec3<f32>(ja, jb, jd);
    return out;
}

struct LensRay {
    n: vec2<f32>,
    du: vec2<f32>,
    dv: vec2<f32>,
    alpha: f32,
    vig: f32,
};

fn lens_ray(px: u32, py: u32) -> LensRay {
    let f = P.intrinsics;
    let a = P.inverse;
    let td = vec2<f32>((f32(px) - f.z) / f.x, (f32(py) - f.w) / f.y);
    let d2 = dot(td, td);
    let q0 = td * (1.0 + d2 * (a.x + d2 * (a.y + d2 * (a.z + d2 * a.w))));
    let s1 = newton_step(q0, td);
    let s2 = newton_step(s1.q, td);
    let q = s2.q;
    let ja = s2.j.x;
    let jb = s2.j.y;
    let jd = s2.j.z;
    var out: LensRay;
    out.n = q;
    let det = ja * jd - jb * jb;
    out.du = vec2<f32>(jd, -jb) / (det * f.x);
    out.dv = vec2<f32>(-jb, ja) / (det * f.y);
    let m = dot(q, q) + 1.0;
    let du_dot = dot(q, out.du);
    let dv_dot = dot(q, out.dv);
    let ru = max(dot(out.du, out.du) - du_dot * du_dot / m, 0.0);
    let rv = max(dot(out.dv, out.dv) - dv_dot * dv_dot / m, 0.0);
    // sqrt(sqrt(ru) / sqrt(m) · sqrt(rv) / sqrt(m))
    out.alpha = sqrt(sqrt(ru * rv) / m);
    out.vig = 1.0 + P.distortion2.y * (1.0 / (m * m) - 1.0);
    return out;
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
    let c = textureLoad(rays, vec2<i32>(i32(x), i32(y + P.offsets.x)), 0);
    let samples = max(P.size.w, 1u);
    var acc = vec3<f32>(0.0);
    var out: Shaded;
    out.depth = bitcast<f32>(0x7f800000u); // +inf: nothing hit
    out.id = 0u;
    if (!MULTI_SAMPLE) {
        let d = world_dir(P.r0x.xyz, P.r0y.xyz, P.r0z.xyz, c.xy);
        let hit = trace(P.p0.xyz, d, c.z, truth, vec2<u32>(x, y), tile_mask);
        acc = hit.radiance;
        if (truth) {
            out.depth = select(out.depth, hit.t / length(vec3<f32>(c.xy, 1.0)), hit.t < FAR);
            out.id = hit.id;
        }
    } else {
        // Sub-pixel offsets along the inverse's Jacobian.
        let lr = lens_ray(x, y);
        let du = lr.du;
        let dv = lr.dv;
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

// One workgroup is one 16 × 16 pixel tile, its 64 invocations 4 across and 16 down. The size
// is flat because lavapipe vectorises along x only (x = 4 would leave half of its 8 lanes idle).
@compute @workgroup_size(64, 1, 1)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let w = P.size.x;
    let h = P.size.y;
    let x0 = wg.x * 16u + (li % 4u) * 4u;
    let y = wg.y * 16u + li / 4u;
    if (x0 >= w || y >= h) {
        return;
    }
    let truth = TRUTH;
    let rgb = RGB;
    let tile = wg.y * P.seeds.y + wg.x;
    let tile_mask = T.masks[tile / 4u][tile % 4u];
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

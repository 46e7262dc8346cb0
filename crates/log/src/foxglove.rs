//! Foxglove well-known schemas (JSON encoding) for viewing a log: the JSON Schemas we register
//! and the conversions from m7 payloads. Foxglove recognises a channel by its schema *name*
//! (`foxglove.SceneUpdate`, ...) and message encoding `json`.

use base64::Engine as _;
use msgs::{FrameHeader, Truth, robot_kind, robot_mode};
use serde_json::{Value, json};

fn num() -> Value {
    json!({"type": "number"})
}
fn int() -> Value {
    json!({"type": "integer"})
}
fn string() -> Value {
    json!({"type": "string"})
}
fn boolean() -> Value {
    json!({"type": "boolean"})
}
fn obj(title: &str, props: Value) -> Value {
    json!({"title": title, "type": "object", "properties": props})
}
fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}
fn time() -> Value {
    obj("time", json!({"sec": int(), "nsec": int()}))
}
fn vector3() -> Value {
    obj(
        "foxglove.Vector3",
        json!({"x": num(), "y": num(), "z": num()}),
    )
}
fn quaternion() -> Value {
    obj(
        "foxglove.Quaternion",
        json!({"x": num(), "y": num(), "z": num(), "w": num()}),
    )
}
fn pose() -> Value {
    obj(
        "foxglove.Pose",
        json!({"position": vector3(), "orientation": quaternion()}),
    )
}
fn color() -> Value {
    obj(
        "foxglove.Color",
        json!({"r": num(), "g": num(), "b": num(), "a": num()}),
    )
}

/// JSON Schema of `foxglove.FrameTransform`.
pub fn frame_transform_schema() -> Value {
    obj(
        "foxglove.FrameTransform",
        json!({"timestamp": time(), "parent_frame_id": string(), "child_frame_id": string(),
               "translation": vector3(), "rotation": quaternion()}),
    )
}

/// JSON Schema of `foxglove.Log`.
pub fn log_schema() -> Value {
    obj(
        "foxglove.Log",
        json!({"timestamp": time(), "level": int(), "message": string(), "name": string(),
               "file": string(), "line": int()}),
    )
}

/// `foxglove.Log` of a [`msgs::LogText`]: MAVLink severity 0–2 → fatal (5), 3 → error (4),
/// 4 → warning (3), 5–6 → info (2), 7 → debug (1).
pub fn log_message(t: &msgs::LogText) -> Value {
    let level = match t.severity {
        0..=2 => 5,
        3 => 4,
        4 => 3,
        5 | 6 => 2,
        _ => 1,
    };
    json!({"timestamp": stamp(t.header.stamp_ns), "level": level, "message": t.as_str(),
           "name": if t.source == 0 { "autopilot" } else { "m7" }, "file": "", "line": 0})
}

/// JSON Schema of `foxglove.PoseInFrame`.
pub fn pose_in_frame_schema() -> Value {
    obj(
        "foxglove.PoseInFrame",
        json!({"timestamp": time(), "frame_id": string(), "pose": pose()}),
    )
}

/// JSON Schema of `foxglove.CompressedImage`.
pub fn compressed_image_schema() -> Value {
    obj(
        "foxglove.CompressedImage",
        json!({"timestamp": time(), "frame_id": string(), "format": string(),
               "data": {"type": "string", "contentEncoding": "base64"}}),
    )
}

/// JPEG quality of the thumbnails `[-]` (1–100).
pub const THUMBNAIL_QUALITY: u8 = 85;

/// JSON Schema of `foxglove.SceneUpdate` (the primitives m7 uses, plus the empty lists).
pub fn scene_update_schema() -> Value {
    let cube = obj(
        "foxglove.CubePrimitive",
        json!({"pose": pose(), "size": vector3(), "color": color()}),
    );
    let sphere = obj(
        "foxglove.SpherePrimitive",
        json!({"pose": pose(), "size": vector3(), "color": color()}),
    );
    let cylinder = obj(
        "foxglove.CylinderPrimitive",
        json!({"pose": pose(), "size": vector3(), "bottom_scale": num(), "top_scale": num(), "color": color()}),
    );
    let point = obj(
        "foxglove.Point3",
        json!({"x": num(), "y": num(), "z": num()}),
    );
    let line = obj(
        "foxglove.LinePrimitive",
        json!({"type": int(), "pose": pose(), "thickness": num(), "scale_invariant": boolean(),
               "points": array(point), "color": color(), "colors": array(color()), "indices": array(int())}),
    );
    let text = obj(
        "foxglove.TextPrimitive",
        json!({"pose": pose(), "billboard": boolean(), "font_size": num(), "scale_invariant": boolean(),
               "color": color(), "text": string()}),
    );
    let kv = obj(
        "foxglove.KeyValuePair",
        json!({"key": string(), "value": string()}),
    );
    let entity = obj(
        "foxglove.SceneEntity",
        json!({"timestamp": time(), "frame_id": string(), "id": string(), "lifetime": time(),
               "frame_locked": boolean(), "metadata": array(kv), "arrows": array(json!({"type": "object"})),
               "cubes": array(cube), "spheres": array(sphere), "cylinders": array(cylinder),
               "lines": array(line), "triangles": array(json!({"type": "object"})), "texts": array(text),
               "models": array(json!({"type": "object"}))}),
    );
    let deletion = obj(
        "foxglove.SceneEntityDeletion",
        json!({"timestamp": time(), "type": int(), "id": string()}),
    );
    obj(
        "foxglove.SceneUpdate",
        json!({"deletions": array(deletion), "entities": array(entity)}),
    )
}

/// `{sec, nsec}` of a stamp `[ns]`.
pub fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn v3(p: [f32; 3]) -> Value {
    json!({"x": p[0], "y": p[1], "z": p[2]})
}
fn q4(q: [f32; 4]) -> Value {
    json!({"x": q[0], "y": q[1], "z": q[2], "w": q[3]})
}
fn rgba(r: f32, g: f32, b: f32, a: f32) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}
fn yaw_quat(yaw: f32) -> [f32; 4] {
    [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
}

/// A JSON number, `null` for NaN or infinity (JSON has neither).
fn jnum(x: f32) -> String {
    if x.is_finite() {
        format!("{x:?}") // Debug keeps a ".0" or an exponent: it reads back as a float
    } else {
        "null".into()
    }
}

fn jstamp(ns: u64) -> String {
    format!(
        "{{\"sec\":{},\"nsec\":{}}}",
        ns / 1_000_000_000,
        ns % 1_000_000_000
    )
}

fn jv3(p: [f32; 3]) -> String {
    format!(
        "{{\"x\":{},\"y\":{},\"z\":{}}}",
        jnum(p[0]),
        jnum(p[1]),
        jnum(p[2])
    )
}

fn jq4(q: [f32; 4]) -> String {
    format!(
        "{{\"x\":{},\"y\":{},\"z\":{},\"w\":{}}}",
        jnum(q[0]),
        jnum(q[1]),
        jnum(q[2]),
        jnum(q[3])
    )
}

/// `foxglove.FrameTransform` `parent` → `child` from a pose in world ENU, as JSON text
/// (formatted directly: this runs at the truth rate). Frame ids must not need escaping.
pub fn frame_transform(
    ns: u64,
    parent: &str,
    child: &str,
    position: [f32; 3],
    orientation: [f32; 4],
) -> String {
    format!(
        "{{\"timestamp\":{},\"parent_frame_id\":\"{parent}\",\"child_frame_id\":\"{child}\",\"translation\":{},\"rotation\":{}}}",
        jstamp(ns),
        jv3(position),
        jq4(orientation)
    )
}

/// `foxglove.PoseInFrame` in `frame`, as JSON text.
pub fn pose_in_frame(ns: u64, frame: &str, position: [f32; 3], orientation: [f32; 4]) -> String {
    format!(
        "{{\"timestamp\":{},\"frame_id\":\"{frame}\",\"pose\":{{\"position\":{},\"orientation\":{}}}}}",
        jstamp(ns),
        jv3(position),
        jq4(orientation)
    )
}

/// A `foxglove.SceneEntity` as a JSON value (the rare views: trajectories, the arena).
fn entity(
    ns: u64,
    id: String,
    cubes: Vec<Value>,
    cylinders: Vec<Value>,
    lines: Vec<Value>,
) -> Value {
    json!({"timestamp": stamp(ns), "frame_id": "world", "id": id, "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": false, "metadata": [], "arrows": [], "cubes": cubes, "spheres": [],
           "cylinders": cylinders, "lines": lines, "triangles": [], "texts": [], "models": []})
}

fn jrgba(r: f32, g: f32, b: f32, a: f32) -> String {
    format!(
        "{{\"r\":{},\"g\":{},\"b\":{},\"a\":{}}}",
        jnum(r),
        jnum(g),
        jnum(b),
        jnum(a)
    )
}

/// A `foxglove.CylinderPrimitive` (`cylinder`) or `CubePrimitive` as JSON text.
fn jprimitive(
    cylinder: bool,
    position: [f32; 3],
    q: [f32; 4],
    size: [f32; 3],
    color: &str,
) -> String {
    format!(
        "{{\"pose\":{{\"position\":{},\"orientation\":{}}},\"size\":{},{}\"color\":{color}}}",
        jv3(position),
        jq4(q),
        jv3(size),
        if cylinder {
            "\"bottom_scale\":1.0,\"top_scale\":1.0,"
        } else {
            ""
        }
    )
}

/// A `foxglove.SceneEntity` in `world` with these cubes and cylinders (JSON texts), as JSON
/// text. Ids must not need escaping.
fn jentity(ns: u64, id: &str, cubes: &[String], cylinders: &[String]) -> String {
    format!(
        "{{\"timestamp\":{},\"frame_id\":\"world\",\"id\":\"{id}\",\"lifetime\":{{\"sec\":0,\"nsec\":0}},\"frame_locked\":false,\"metadata\":[],\"arrows\":[],\"cubes\":[{}],\"spheres\":[],\"cylinders\":[{}],\"lines\":[],\"triangles\":[],\"texts\":[],\"models\":[]}}",
        jstamp(ns),
        cubes.join(","),
        cylinders.join(",")
    )
}

/// The robots of a [`Truth`] as a `foxglove.SceneUpdate` (JSON text, formatted directly: it
/// runs at 10 Hz for 14 robots): targets as discs with their plate colour, obstacles grey with
/// their pole; removed robots are deleted.
pub fn truth_scene(t: &Truth) -> String {
    let ns = t.header.stamp_ns;
    let mut entities = Vec::new();
    let mut deletions = Vec::new();
    for r in t.robots.iter().take(t.robot_count as usize) {
        let id = format!("robot{}", r.id);
        if r.mode == robot_mode::LEFT_FIELD {
            deletions.push(format!(
                "{{\"timestamp\":{},\"type\":0,\"id\":\"{id}\"}}",
                jstamp(ns)
            ));
            continue;
        }
        let q = yaw_quat(r.heading);
        let [x, y, _] = r.position;
        let mut cylinders = Vec::new();
        let mut cubes = Vec::new();
        if r.kind == robot_kind::OBSTACLE {
            let grey = jrgba(0.5, 0.5, 0.5, 1.0);
            cylinders.push(jprimitive(true, [x, y, 0.1], q, [0.34, 0.34, 0.2], &grey));
            let h = r.pole_height.max(0.0);
            let white = jrgba(0.9, 0.9, 0.9, 1.0);
            cylinders.push(jprimitive(
                true,
                [x, y, h / 2.0],
                q,
                [0.05, 0.05, h],
                &white,
            ));
        } else {
            let c = if r.color == msgs::color::GREEN {
                jrgba(0.1, 0.8, 0.2, 1.0)
            } else {
                jrgba(0.9, 0.1, 0.1, 1.0)
            };
            cylinders.push(jprimitive(true, [x, y, 0.05], q, [0.34, 0.34, 0.1], &c));
            // A small cube at the front shows the heading.
            let (s, co) = r.heading.sin_cos();
            let black = jrgba(0.1, 0.1, 0.1, 1.0);
            cubes.push(jprimitive(
                false,
                [x + 0.15 * co, y + 0.15 * s, 0.11],
                q,
                [0.04, 0.1, 0.02],
                &black,
            ));
        }
        entities.push(jentity(ns, &id, &cubes, &cylinders));
    }
    format!(
        "{{\"deletions\":[{}],\"entities\":[{}]}}",
        deletions.join(","),
        entities.join(",")
    )
}

/// Tracker estimates as a `foxglove.SceneUpdate` (JSON text, at the tracks' 30 Hz): one
/// translucent disc per track whose diameter is four standard deviations of its position (the
/// larger axis).
pub fn tracks_scene(t: &msgs::Tracks) -> String {
    let ns = t.header.stamp_ns;
    let entities: Vec<String> = t
        .tracks
        .iter()
        .take(t.count as usize)
        .map(|tr| {
            let sd = tr.covariance[0].max(tr.covariance[4]).max(0.0).sqrt();
            let d = (4.0 * sd).max(0.34);
            let c = match tr.color {
                msgs::color::GREEN => jrgba(0.1, 0.8, 0.2, 0.4),
                msgs::color::RED => jrgba(0.9, 0.1, 0.1, 0.4),
                _ => jrgba(0.5, 0.5, 0.5, 0.4),
            };
            let cyl = jprimitive(
                true,
                [tr.position[0], tr.position[1], 0.15],
                yaw_quat(tr.heading),
                [d, d, 0.02],
                &c,
            );
            jentity(ns, &format!("track{}", tr.id), &[], &[cyl])
        })
        .collect();
    format!("{{\"deletions\":[],\"entities\":[{}]}}", entities.join(","))
}

/// A planned trajectory as a `foxglove.SceneUpdate`: its path as a line strip, sampled every
/// 50 ms from the message's polynomials, and a sphere at its end. One entity (`trajectory`),
/// replaced by each new plan.
pub fn trajectory_scene(t: &msgs::Trajectory) -> Value {
    let ns = t.header.stamp_ns;
    let n = (t.segment_count as usize).min(msgs::MAX_TRAJ_SEGMENTS);
    let eval =
        |c: &[f32; msgs::TRAJ_COEFFS], tau: f32| c.iter().rev().fold(0.0, |s, &k| s * tau + k);
    let mut points = Vec::new();
    let mut last = None;
    for i in 0..n {
        // A duration that is not finite (a corrupt message) draws nothing; at most 500
        // points per segment.
        let d = t.segment_durations[i];
        if !(d.is_finite() && d >= 0.0) {
            continue;
        }
        let steps = ((d / 0.05).ceil() as usize).clamp(1, 500);
        for k in 0..=steps {
            if i > 0 && k == 0 {
                continue;
            }
            let tau = d * k as f32 / steps as f32;
            let c = &t.coefficients[i];
            let p = [eval(&c[0], tau), eval(&c[1], tau), eval(&c[2], tau)];
            points.push(v3(p));
            last = Some(p);
        }
    }
    let identity =
        json!({"position": v3([0.0, 0.0, 0.0]), "orientation": q4([0.0, 0.0, 0.0, 1.0])});
    let line = json!({"type": 0, "pose": identity, "thickness": 0.04, "scale_invariant": false,
        "points": points, "color": rgba(0.2, 0.6, 1.0, 1.0), "colors": [], "indices": []});
    let mut e = entity(ns, "trajectory".into(), vec![], vec![], vec![line]);
    if let Some(p) = last {
        e["spheres"] = json!([{"pose": {"position": v3(p), "orientation": q4([0.0, 0.0, 0.0, 1.0])},
            "size": v3([0.15, 0.15, 0.15]), "color": rgba(0.2, 0.6, 1.0, 1.0)}]);
    }
    json!({"deletions": [], "entities": [e]})
}

/// The arena: 20 m × 20 m floor grid, green goal edge (y = 20) and red edge (y = 0).
pub fn arena_scene(ns: u64, size: f32) -> Value {
    let mut points = Vec::new();
    let n = size.round() as i32;
    for i in 0..=n {
        let c = i as f32;
        points.push(v3([c, 0.0, 0.0]));
        points.push(v3([c, size, 0.0]));
        points.push(v3([0.0, c, 0.0]));
        points.push(v3([size, c, 0.0]));
    }
    let identity =
        json!({"position": v3([0.0, 0.0, 0.0]), "orientation": q4([0.0, 0.0, 0.0, 1.0])});
    let grid = json!({"type": 2, "pose": identity, "thickness": 0.05, "scale_invariant": false, "points": points,
        "color": rgba(1.0, 1.0, 1.0, 1.0), "colors": [], "indices": []});
    let green = json!({"type": 0, "pose": identity, "thickness": 0.1, "scale_invariant": false,
        "points": [v3([0.0, size, 0.0]), v3([size, size, 0.0])], "color": rgba(0.1, 0.8, 0.2, 1.0), "colors": [], "indices": []});
    let red = json!({"type": 0, "pose": identity, "thickness": 0.1, "scale_invariant": false,
        "points": [v3([0.0, 0.0, 0.0]), v3([size, 0.0, 0.0])], "color": rgba(0.9, 0.1, 0.1, 1.0), "colors": [], "indices": []});
    json!({"deletions": [], "entities": [entity(ns, "arena".into(), vec![], vec![], vec![grid, green, red])]})
}

/// A camera frame downscaled by an integer `factor` (box filter) and JPEG-encoded at
/// [`THUMBNAIL_QUALITY`], as `foxglove.CompressedImage`: a 160 × 120 rgb thumbnail of a
/// rendered frame is about 2.9 KB instead of the 77 KB of base64 raw pixels. `None` for an
/// unknown pixel format, a buffer shorter than the header says, a frame smaller than the
/// factor, or one the encoder refuses.
pub fn thumbnail(h: &FrameHeader, pixels: &[u8], factor: u32, frame_id: &str) -> Option<Value> {
    let (w, ht, bpp, out) = downscale(h, pixels, factor)?;
    let color = if bpp == 3 {
        jpeg_encoder::ColorType::Rgb
    } else {
        jpeg_encoder::ColorType::Luma
    };
    let mut jpeg = Vec::with_capacity(out.len() / 8);
    jpeg_encoder::Encoder::new(&mut jpeg, THUMBNAIL_QUALITY)
        .encode(&out, u16::try_from(w).ok()?, u16::try_from(ht).ok()?, color)
        .ok()?;
    Some(
        json!({"timestamp": stamp(h.header.stamp_ns), "frame_id": frame_id, "format": "jpeg",
        "data": base64::engine::general_purpose::STANDARD.encode(&jpeg)}),
    )
}

/// The frame box-filtered by `factor`: (width, height, bytes per pixel, pixels).
fn downscale(
    h: &FrameHeader,
    pixels: &[u8],
    factor: u32,
) -> Option<(usize, usize, usize, Vec<u8>)> {
    let bpp = h.bytes_per_pixel()? as usize;
    if pixels.len() < h.buffer_len() || factor == 0 {
        return None;
    }
    let f = factor as usize;
    let (w, ht) = (h.width as usize / f, h.height as usize / f);
    let stride = h.stride as usize;
    let mut out = Vec::with_capacity(w * ht * bpp);
    for y in 0..ht {
        for x in 0..w {
            for c in 0..bpp {
                let mut acc = 0u32;
                for dy in 0..f {
                    let row = (y * f + dy) * stride;
                    for dx in 0..f {
                        acc += pixels[row + (x * f + dx) * bpp + c] as u32;
                    }
                }
                out.push((acc / (f * f) as u32) as u8);
            }
        }
    }
    if w == 0 || ht == 0 {
        return None;
    }
    Some((w, ht, bpp, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::pixel_format;

    #[test]
    fn thumbnail_averages_blocks() {
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 4,
            pixel_format: pixel_format::MONO8,
            ..Default::default()
        };
        let px = [0u8, 2, 10, 20, 4, 6, 30, 40];
        let (w, ht, bpp, data) = downscale(&h, &px, 2).unwrap();
        assert_eq!((w, ht, bpp), (2, 1, 1));
        assert_eq!(data, vec![3, 25]);
    }

    #[test]
    fn thumbnail_is_a_jpeg_of_the_downscaled_frame() {
        let (w, ht) = (64u32, 48u32);
        let h = FrameHeader {
            width: w,
            height: ht,
            stride: w * 3,
            pixel_format: pixel_format::RGB8,
            ..Default::default()
        };
        let px: Vec<u8> = (0..w * ht * 3)
            .map(|i| ((i / 3) % w * 3 + (i % 3) * 20) as u8)
            .collect();
        let t = thumbnail(&h, &px, 4, "cam").unwrap();
        assert_eq!(t["format"], "jpeg");
        let data = base64::engine::general_purpose::STANDARD
            .decode(t["data"].as_str().unwrap())
            .unwrap();
        // A JPEG: SOI first, EOI last.
        assert_eq!(&data[..2], &[0xFF, 0xD8]);
        assert_eq!(&data[data.len() - 2..], &[0xFF, 0xD9]);
        // A buffer shorter than the header says has no thumbnail.
        assert!(thumbnail(&h, &px[..8], 4, "cam").is_none());
    }

    #[test]
    fn hand_formatted_views_are_the_json_the_value_builders_would_write() {
        let tf: Value = serde_json::from_str(&frame_transform(
            3_000_000_007,
            "world",
            "base_link",
            [1.5, -2.0, 0.25],
            [0.0, 0.0, 0.5, f32::NAN],
        ))
        .unwrap();
        assert_eq!(
            tf,
            json!({"timestamp": {"sec": 3, "nsec": 7}, "parent_frame_id": "world", "child_frame_id": "base_link",
                   "translation": {"x": 1.5, "y": -2.0, "z": 0.25}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.5, "w": null}})
        );
        let p: Value = serde_json::from_str(&pose_in_frame(
            12,
            "world",
            [1e-7, 3.0, 1e9],
            [0.0, 0.0, 0.0, 1.0],
        ))
        .unwrap();
        assert_eq!(p["pose"]["position"]["x"].as_f64().unwrap() as f32, 1e-7);
        assert_eq!(p["pose"]["position"]["z"].as_f64().unwrap(), 1e9);
        assert_eq!(p["timestamp"], json!({"sec": 0, "nsec": 12}));
    }

    #[test]
    fn statustext_becomes_a_foxglove_log_with_the_level_mapped() {
        let t = msgs::LogText::new(2_500_000_000, 4, 0, "Failsafe: offboard setpoints lost");
        let v = log_message(&t);
        assert_eq!(v["level"], 3, "MAV_SEVERITY_WARNING → warning");
        assert_eq!(v["message"], "Failsafe: offboard setpoints lost");
        assert_eq!(v["timestamp"], json!({"sec": 2, "nsec": 500_000_000}));
        assert_eq!(log_message(&msgs::LogText::new(0, 2, 0, "x"))["level"], 5);
        assert_eq!(log_message(&msgs::LogText::new(0, 6, 0, "x"))["level"], 2);
        // Cut at a character boundary, never inside one.
        let long = "é".repeat(40);
        assert_eq!(msgs::LogText::new(0, 6, 0, &long).as_str(), "é".repeat(28));
    }

    #[test]
    fn stamps_split_seconds() {
        assert_eq!(stamp(3_000_000_007), json!({"sec": 3, "nsec": 7}));
    }
}

#[cfg(test)]
mod trajectory_tests {
    use super::*;

    #[test]
    fn the_trajectory_view_draws_the_polynomials_path() {
        let mut t = msgs::Trajectory {
            segment_count: 2,
            duration: 3.0,
            ..Default::default()
        };
        t.segment_durations[0] = 1.0;
        t.segment_durations[1] = 2.0;
        // x = 1 + 2τ on the first segment, then x = 3 + τ, y = τ²; z = 2.
        t.coefficients[0][0][0] = 1.0;
        t.coefficients[0][0][1] = 2.0;
        t.coefficients[0][2][0] = 2.0;
        t.coefficients[1][0][0] = 3.0;
        t.coefficients[1][0][1] = 1.0;
        t.coefficients[1][1][2] = 1.0;
        t.coefficients[1][2][0] = 2.0;
        let v = trajectory_scene(&t);
        let pts = v["entities"][0]["lines"][0]["points"].as_array().unwrap();
        assert_eq!(pts.len(), 21 + 40, "every 50 ms, knots once");
        assert_eq!(pts[0]["x"], 1.0);
        let end = &v["entities"][0]["spheres"][0]["pose"]["position"];
        assert_eq!(
            (end["x"].as_f64(), end["y"].as_f64()),
            (Some(5.0), Some(4.0))
        );
        assert_eq!(end["z"].as_f64(), Some(2.0));
    }
}

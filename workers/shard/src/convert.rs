//! Records ↔ protobuf messages (vega.* and Foxglove).

use prost::bytes::Bytes;
use vega_geometry::{CellCounts, Grid, GridSpec, GroundPlane, Leveling};
use vega_proto::foxglove as fg;
use vega_proto::vega;

use crate::records::{DroppedGoalRecord, FrameRecord, GoalKindRecord, GoalRecord, ModalityRecord, RejectRecord, TrajectoryRecord};
use crate::FRAME_PERIOD_NS;

/// Axis order of vega's arrays, as written in `GridInfo.axis_order`.
pub(crate) const AXIS_ORDER: &str = "x_major";
/// Frame ids of the Foxglove messages.
pub(crate) const ROBOT_FRAME: &str = "robot";
pub(crate) const CAMERA_FRAME: &str = "camera";
pub(crate) const ESDF_FIELD: &str = "esdf";
pub(crate) const CLASS_FIELD: &str = "class";

pub(crate) fn log_time(frame_id: u64) -> u64 {
    frame_id * FRAME_PERIOD_NS
}

fn stamp(frame_id: u64) -> fg::Timestamp {
    let t = log_time(frame_id);
    fg::Timestamp::new((t / 1_000_000_000) as u32, (t % 1_000_000_000) as u32)
}

fn bbox_msg(b: &[f32; 4]) -> vega::BoundingBox {
    vega::BoundingBox { x1: b[0], y1: b[1], x2: b[2], y2: b[3] }
}

fn bbox_rec(b: &vega::BoundingBox) -> [f32; 4] {
    [b.x1, b.y1, b.x2, b.y2]
}

fn modality_msg(m: ModalityRecord) -> vega::Modality {
    match m {
        ModalityRecord::Text => vega::Modality::Text,
        ModalityRecord::Box => vega::Modality::Box,
        ModalityRecord::Waypoint => vega::Modality::Waypoint,
    }
}

fn flatten<const N: usize>(v: &[[f32; N]]) -> Vec<f32> {
    v.iter().flat_map(|a| a.iter().copied()).collect()
}

fn unflatten<const N: usize>(v: &[f32], what: &str) -> Result<Vec<[f32; N]>, String> {
    if !v.len().is_multiple_of(N) {
        return Err(format!("{what} has {} floats, not a multiple of {N}", v.len()));
    }
    Ok(v.chunks_exact(N).map(|c| std::array::from_fn(|i| c[i])).collect())
}

fn finite_min_max(data: &[f32]) -> (f32, f32) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for &v in data {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi { (0.0, 0.0) } else { (lo, hi) }
}

pub(crate) fn frame_info(r: &FrameRecord) -> vega::FrameInfo {
    let s = &r.esdf.spec;
    let (esdf_min, esdf_max) = finite_min_max(&r.esdf.data);
    vega::FrameInfo {
        frame_id: r.frame_id,
        source_timestamp_ns: r.timestamp_ns,
        image_width: r.width,
        image_height: r.height,
        intrinsics: Some(vega::Intrinsics {
            fx: r.intrinsics[0],
            fy: r.intrinsics[1],
            cx: r.intrinsics[2],
            cy: r.intrinsics[3],
        }),
        detections: r
            .detections
            .iter()
            .map(|(label, b)| vega::Detection { label: label.clone(), r#box: Some(bbox_msg(b)) })
            .collect(),
        plane: Some(vega::GroundPlane {
            normal_x: r.plane.normal[0],
            normal_y: r.plane.normal[1],
            normal_z: r.plane.normal[2],
            offset: r.plane.offset,
            n_inliers: r.plane.n_inliers as u64,
            inlier_ratio: r.plane.inlier_ratio,
            rms_residual: r.plane.rms_residual,
        }),
        leveling: Some(vega::Leveling {
            rotation: r.leveling.rotation.iter().flat_map(|row| row.iter().copied()).collect(),
            translation: r.leveling.translation.to_vec(),
            camera_height: r.leveling.camera_height,
            pitch: r.leveling.pitch,
            roll: r.leveling.roll,
        }),
        n_valid: r.n_valid as u64,
        counts: Some(vega::CellCounts {
            free: r.counts.free as u64,
            occupied: r.counts.occupied as u64,
            unknown: r.counts.unknown as u64,
        }),
        esdf_min,
        esdf_max,
        grid: Some(vega::GridInfo {
            nx: s.nx as u32,
            ny: s.ny as u32,
            resolution: s.resolution,
            origin_x: s.origin_x,
            origin_y: s.origin_y,
            axis_order: AXIS_ORDER.to_string(),
        }),
    }
}

pub(crate) fn frame_goals(r: &FrameRecord) -> vega::FrameGoals {
    vega::FrameGoals {
        frame_id: r.frame_id,
        goals: r
            .goals
            .iter()
            .map(|g| vega::Goal {
                index: g.index,
                kind: match g.kind {
                    GoalKindRecord::Object => vega::GoalKind::Object as i32,
                    GoalKindRecord::FreeSpace => vega::GoalKind::FreeSpace as i32,
                },
                label: g.label.clone(),
                r#box: g.bbox.as_ref().map(bbox_msg),
                waypoint_x: g.waypoint[0],
                waypoint_y: g.waypoint[1],
                modalities: g.modalities().into_iter().map(|m| modality_msg(m) as i32).collect(),
            })
            .collect(),
        trajectories: r
            .trajectories
            .iter()
            .map(|t| vega::Trajectory {
                goal_index: t.goal_index,
                dt: t.dt,
                controls: flatten(&t.controls),
                poses: flatten(&t.poses),
                path_dt: t.path_dt,
                path_100hz: flatten(&t.path_100hz),
                cost: t.cost,
                reached: t.reached,
                collision_free: t.collision_free,
                min_clearance: t.min_clearance,
                final_dist: t.final_dist,
                closest_dist: t.closest_dist,
            })
            .collect(),
        dropped: r
            .dropped
            .iter()
            .map(|d| vega::DroppedGoal {
                label: d.label.clone(),
                r#box: Some(bbox_msg(&d.bbox)),
                reason_code: d.code.clone(),
                message: d.message.clone(),
            })
            .collect(),
    }
}

pub(crate) fn reject(r: &RejectRecord) -> vega::FrameReject {
    vega::FrameReject {
        frame_id: r.frame_id,
        source_timestamp_ns: r.timestamp_ns,
        stage: r.stage.clone(),
        code: r.code.clone(),
        message: r.message.clone(),
    }
}

pub(crate) fn reject_record(m: vega::FrameReject) -> RejectRecord {
    RejectRecord {
        frame_id: m.frame_id,
        timestamp_ns: m.source_timestamp_ns,
        stage: m.stage,
        code: m.code,
        message: m.message,
    }
}

pub(crate) fn compressed_image(r: &FrameRecord) -> fg::CompressedImage {
    fg::CompressedImage {
        timestamp: Some(stamp(r.frame_id)),
        frame_id: CAMERA_FRAME.to_string(),
        data: Bytes::copy_from_slice(&r.rgb_jpeg),
        format: "jpeg".to_string(),
    }
}

fn grid_pose(spec: &GridSpec) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 { x: spec.origin_x as f64, y: spec.origin_y as f64, z: 0.0 }),
        orientation: Some(fg::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
    }
}

/// A Foxglove grid of one field, transposed from vega's x-major layout to Foxglove's y-major rows.
fn foxglove_grid<T: Copy>(
    frame_id: u64,
    grid: &Grid<T>,
    field: &str,
    ty: fg::packed_element_field::NumericType,
    to_le: impl Fn(T, &mut Vec<u8>),
) -> fg::Grid {
    let s = &grid.spec;
    let size = std::mem::size_of::<T>();
    let mut data = Vec::with_capacity(s.len() * size);
    for iy in 0..s.ny {
        for ix in 0..s.nx {
            to_le(grid.data[s.index(ix, iy)], &mut data);
        }
    }
    fg::Grid {
        timestamp: Some(stamp(frame_id)),
        frame_id: ROBOT_FRAME.to_string(),
        pose: Some(grid_pose(s)),
        column_count: s.nx as u32,
        cell_size: Some(fg::Vector2 { x: s.resolution as f64, y: s.resolution as f64 }),
        row_stride: (s.nx * size) as u32,
        cell_stride: size as u32,
        fields: vec![fg::PackedElementField { name: field.to_string(), offset: 0, r#type: ty as i32 }],
        data: Bytes::from(data),
    }
}

pub(crate) fn esdf_grid(r: &FrameRecord) -> fg::Grid {
    foxglove_grid(r.frame_id, &r.esdf, ESDF_FIELD, fg::packed_element_field::NumericType::Float32, |v, out| {
        out.extend_from_slice(&v.to_le_bytes())
    })
}

pub(crate) fn classes_grid(r: &FrameRecord) -> fg::Grid {
    foxglove_grid(r.frame_id, &r.classes, CLASS_FIELD, fg::packed_element_field::NumericType::Uint8, |v, out| {
        out.push(v)
    })
}

/// Reads a grid written by [`foxglove_grid`] back into vega's x-major layout.
fn grid_back<T: Copy + Default, const N: usize>(
    g: &fg::Grid,
    spec: GridSpec,
    field: &str,
    ty: fg::packed_element_field::NumericType,
    from_le: impl Fn([u8; N]) -> T,
) -> Result<Grid<T>, String> {
    let (nx, ny) = (spec.nx, spec.ny);
    let expected_fields = [(field, 0u32, ty as i32)];
    let fields: Vec<(&str, u32, i32)> = g.fields.iter().map(|f| (f.name.as_str(), f.offset, f.r#type)).collect();
    if fields != expected_fields {
        return Err(format!("grid fields are {fields:?}, expected {expected_fields:?}"));
    }
    if g.column_count as usize != nx || g.cell_stride as usize != N || g.row_stride as usize != nx * N {
        return Err(format!(
            "grid layout column_count {} row_stride {} cell_stride {} does not match nx {nx} × {N} bytes",
            g.column_count, g.row_stride, g.cell_stride
        ));
    }
    if g.data.len() != nx * ny * N {
        return Err(format!("grid holds {} bytes, expected {nx}×{ny}×{N}", g.data.len()));
    }
    let mut data = vec![T::default(); nx * ny];
    for (k, cell) in g.data.chunks_exact(N).enumerate() {
        let (iy, ix) = (k / nx, k % nx);
        data[spec.index(ix, iy)] = from_le(std::array::from_fn(|i| cell[i]));
    }
    Ok(Grid { spec, data })
}

// ---------------------------------------------------------------------------------------------------------
// Visualisation-only messages.

fn palette(i: u32) -> fg::Color {
    // A fixed, distinguishable palette (tab10).
    const C: [(f64, f64, f64); 10] = [
        (0.122, 0.467, 0.706),
        (1.000, 0.498, 0.055),
        (0.173, 0.627, 0.173),
        (0.839, 0.153, 0.157),
        (0.580, 0.404, 0.741),
        (0.549, 0.337, 0.294),
        (0.890, 0.467, 0.761),
        (0.498, 0.498, 0.498),
        (0.737, 0.741, 0.133),
        (0.090, 0.745, 0.812),
    ];
    let (r, g, b) = C[i as usize % C.len()];
    fg::Color { r, g, b, a: 1.0 }
}

fn goal_name(g: &GoalRecord) -> String {
    match &g.label {
        Some(l) => format!("#{} {l}", g.index),
        None => format!("#{} free", g.index),
    }
}

/// Projects a robot-frame floor point into the image (None behind the camera or with a non-finite result).
fn project(r: &FrameRecord, p: [f32; 2]) -> Option<[f64; 2]> {
    let (rot, t) = (&r.leveling.rotation, &r.leveling.translation);
    let d = [p[0] as f64 - t[0], p[1] as f64 - t[1], -t[2]];
    // p_cam = Rᵀ (p_robot − t)
    let c: [f64; 3] = std::array::from_fn(|j| rot[0][j] * d[0] + rot[1][j] * d[1] + rot[2][j] * d[2]);
    if c[2].is_nan() || c[2] <= 1e-6 {
        return None;
    }
    let [fx, fy, cx, cy] = r.intrinsics;
    let uv = [fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy];
    uv.iter().all(|v| v.is_finite()).then_some(uv)
}

fn pt2(x: f64, y: f64) -> fg::Point2 {
    fg::Point2 { x, y }
}

fn box_loop(b: &[f32; 4], color: fg::Color, thickness: f64, ts: fg::Timestamp) -> fg::PointsAnnotation {
    let (x1, y1, x2, y2) = (b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64);
    fg::PointsAnnotation {
        timestamp: Some(ts),
        r#type: fg::points_annotation::Type::LineLoop as i32,
        points: vec![pt2(x1, y1), pt2(x2, y1), pt2(x2, y2), pt2(x1, y2)],
        outline_color: Some(color),
        outline_colors: vec![],
        fill_color: None,
        thickness,
        metadata: vec![],
    }
}

fn text_at(x: f64, y: f64, text: String, color: fg::Color, ts: fg::Timestamp) -> fg::TextAnnotation {
    fg::TextAnnotation {
        timestamp: Some(ts),
        position: Some(pt2(x, y)),
        text,
        font_size: 14.0,
        text_color: Some(color),
        background_color: Some(fg::Color { r: 0.0, g: 0.0, b: 0.0, a: 0.5 }),
        metadata: vec![],
    }
}

/// Goal boxes and labels (object goals), the projected waypoint of every goal, dropped detections in grey.
pub(crate) fn annotations(r: &FrameRecord) -> fg::ImageAnnotations {
    let ts = stamp(r.frame_id);
    let mut out = fg::ImageAnnotations { timestamp: Some(ts), ..Default::default() };
    for g in &r.goals {
        let color = palette(g.index);
        if let Some(b) = &g.bbox {
            out.points.push(box_loop(b, color, 2.0, ts));
            out.texts.push(text_at(b[0] as f64, b[1] as f64, goal_name(g), color, ts));
        }
        if let Some([u, v]) = project(r, g.waypoint) {
            out.circles.push(fg::CircleAnnotation {
                timestamp: Some(ts),
                position: Some(pt2(u, v)),
                diameter: 10.0,
                thickness: 2.0,
                fill_color: Some(fg::Color { a: 0.6, ..color }),
                outline_color: Some(color),
                metadata: vec![],
            });
            if g.bbox.is_none() {
                out.texts.push(text_at(u + 6.0, v, goal_name(g), color, ts));
            }
        }
    }
    let grey = fg::Color { r: 0.6, g: 0.6, b: 0.6, a: 1.0 };
    for d in &r.dropped {
        out.points.push(box_loop(&d.bbox, grey, 1.0, ts));
        out.texts.push(text_at(d.bbox[0] as f64, d.bbox[3] as f64, format!("{} ({})", d.label, d.code), grey, ts));
    }
    out
}

fn point3(x: f32, y: f32, z: f64) -> fg::Point3 {
    fg::Point3 { x: x as f64, y: y as f64, z }
}

/// Every [`SCENE_POSE_STRIDE`]-th pose and the last one, lifted 2 cm above the floor (visualisation only; the
/// exact poses are in `/vega/goals`).
fn strip_points(poses: &[[f32; 3]]) -> Vec<fg::Point3> {
    let mut pts: Vec<fg::Point3> = poses.iter().step_by(SCENE_POSE_STRIDE).map(|p| point3(p[0], p[1], 0.02)).collect();
    if let Some(last) = poses.last()
        && !(poses.len() - 1).is_multiple_of(SCENE_POSE_STRIDE)
    {
        pts.push(point3(last[0], last[1], 0.02));
    }
    pts
}

/// Pose subsampling of the scene's line strips (every 0.25 s at the paper's 0.05 s).
pub(crate) const SCENE_POSE_STRIDE: usize = 5;

/// A sphere and label per goal and a line strip per trajectory (its poses), in frame `robot`; the previous
/// frame's entities are deleted first.
pub(crate) fn scene(r: &FrameRecord) -> fg::SceneUpdate {
    let ts = stamp(r.frame_id);
    let identity = fg::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };
    let mut update = fg::SceneUpdate {
        deletions: vec![fg::SceneEntityDeletion {
            timestamp: Some(ts),
            r#type: fg::scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }],
        entities: Vec::with_capacity(r.goals.len()),
    };
    for (g, t) in r.goals.iter().zip(&r.trajectories) {
        let color = palette(g.index);
        let line_color = if t.reached && t.collision_free { color } else { fg::Color { a: 0.5, ..color } };
        update.entities.push(fg::SceneEntity {
            timestamp: Some(ts),
            frame_id: ROBOT_FRAME.to_string(),
            id: format!("goal-{}", g.index),
            lifetime: None,
            frame_locked: false,
            metadata: vec![
                fg::KeyValuePair { key: "reached".into(), value: t.reached.to_string() },
                fg::KeyValuePair { key: "collision_free".into(), value: t.collision_free.to_string() },
                fg::KeyValuePair { key: "cost".into(), value: format!("{:.4}", t.cost) },
            ],
            spheres: vec![fg::SpherePrimitive {
                pose: Some(fg::Pose {
                    position: Some(fg::Vector3 { x: g.waypoint[0] as f64, y: g.waypoint[1] as f64, z: 0.1 }),
                    orientation: Some(identity),
                }),
                size: Some(fg::Vector3 { x: 0.2, y: 0.2, z: 0.2 }),
                color: Some(color),
            }],
            lines: vec![fg::LinePrimitive {
                r#type: fg::line_primitive::Type::LineStrip as i32,
                pose: Some(fg::Pose { position: Some(fg::Vector3 { x: 0.0, y: 0.0, z: 0.0 }), orientation: Some(identity) }),
                thickness: 0.03,
                scale_invariant: false,
                points: strip_points(&t.poses),
                color: Some(line_color),
                colors: vec![],
                indices: vec![],
            }],
            texts: vec![fg::TextPrimitive {
                pose: Some(fg::Pose {
                    position: Some(fg::Vector3 { x: g.waypoint[0] as f64, y: g.waypoint[1] as f64, z: 0.35 }),
                    orientation: Some(identity),
                }),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(color),
                text: goal_name(g),
            }],
            ..Default::default()
        });
    }
    update
}

/// Quaternion (x, y, z, w) of a rotation matrix (Shepperd's method).
fn quaternion(m: &[[f64; 3]; 3]) -> fg::Quaternion {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let (x, y, z, w);
    if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        w = 0.25 * s;
        x = (m[2][1] - m[1][2]) / s;
        y = (m[0][2] - m[2][0]) / s;
        z = (m[1][0] - m[0][1]) / s;
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        w = (m[2][1] - m[1][2]) / s;
        x = 0.25 * s;
        y = (m[0][1] + m[1][0]) / s;
        z = (m[0][2] + m[2][0]) / s;
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        w = (m[0][2] - m[2][0]) / s;
        x = (m[0][1] + m[1][0]) / s;
        y = 0.25 * s;
        z = (m[1][2] + m[2][1]) / s;
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        w = (m[1][0] - m[0][1]) / s;
        x = (m[0][2] + m[2][0]) / s;
        y = (m[1][2] + m[2][1]) / s;
        z = 0.25 * s;
    }
    fg::Quaternion { x, y, z, w }
}

/// The camera's pose in the robot frame (`p_robot = R p_cam + t`): parent `robot`, child `camera`.
pub(crate) fn transforms(r: &FrameRecord) -> fg::FrameTransforms {
    let t = &r.leveling.translation;
    fg::FrameTransforms {
        transforms: vec![fg::FrameTransform {
            timestamp: Some(stamp(r.frame_id)),
            parent_frame_id: ROBOT_FRAME.to_string(),
            child_frame_id: CAMERA_FRAME.to_string(),
            translation: Some(fg::Vector3 { x: t[0], y: t[1], z: t[2] }),
            rotation: Some(quaternion(&r.leveling.rotation)),
        }],
    }
}

// ---------------------------------------------------------------------------------------------------------
// Back to records.

fn need<T>(v: Option<T>, what: &str) -> Result<T, String> {
    v.ok_or_else(|| format!("vega.FrameInfo lacks {what}"))
}

/// Rebuilds a frame from its `/vega/frame`, `/vega/goals`, `/camera/image`, `/bev/esdf` and `/bev/classes`
/// messages.
pub(crate) fn frame_record(
    info: vega::FrameInfo,
    goals: vega::FrameGoals,
    image: fg::CompressedImage,
    grids: Option<(&fg::Grid, &fg::Grid)>,
) -> Result<FrameRecord, String> {
    if goals.frame_id != info.frame_id {
        return Err(format!("vega.FrameGoals is for frame {}, vega.FrameInfo for {}", goals.frame_id, info.frame_id));
    }
    let gi = need(info.grid, "grid")?;
    if gi.axis_order != AXIS_ORDER {
        return Err(format!("unknown grid axis order {:?}", gi.axis_order));
    }
    let spec = GridSpec {
        nx: gi.nx as usize,
        ny: gi.ny as usize,
        resolution: gi.resolution,
        origin_x: gi.origin_x,
        origin_y: gi.origin_y,
    };
    let (esdf, classes) = match grids {
        Some((esdf, classes)) => (
            grid_back::<f32, 4>(esdf, spec, ESDF_FIELD, fg::packed_element_field::NumericType::Float32, f32::from_le_bytes)
                .map_err(|e| format!("/bev/esdf: {e}"))?,
            grid_back::<u8, 1>(classes, spec, CLASS_FIELD, fg::packed_element_field::NumericType::Uint8, |b| b[0])
                .map_err(|e| format!("/bev/classes: {e}"))?,
        ),
        None => (Grid { spec, data: Vec::new() }, Grid { spec, data: Vec::new() }),
    };
    if image.format != "jpeg" {
        return Err(format!("/camera/image has format {:?}, expected jpeg", image.format));
    }
    let k = need(info.intrinsics, "intrinsics")?;
    let p = need(info.plane, "plane")?;
    let l = need(info.leveling, "leveling")?;
    if l.rotation.len() != 9 || l.translation.len() != 3 {
        return Err(format!("leveling has {} rotation and {} translation values", l.rotation.len(), l.translation.len()));
    }
    let c = need(info.counts, "counts")?;
    let detections = info
        .detections
        .into_iter()
        .map(|d| Ok((d.label, bbox_rec(&d.r#box.ok_or("a detection lacks its box")?))))
        .collect::<Result<Vec<_>, String>>()?;
    let goal_records = goals
        .goals
        .into_iter()
        .map(|g| {
            let kind = match vega::GoalKind::try_from(g.kind) {
                Ok(vega::GoalKind::Object) => GoalKindRecord::Object,
                Ok(vega::GoalKind::FreeSpace) => GoalKindRecord::FreeSpace,
                _ => return Err(format!("goal {} has unknown kind {}", g.index, g.kind)),
            };
            let rec = GoalRecord {
                index: g.index,
                kind,
                label: g.label,
                bbox: g.r#box.as_ref().map(bbox_rec),
                waypoint: [g.waypoint_x, g.waypoint_y],
            };
            let stored: Vec<i32> = g.modalities;
            let derived: Vec<i32> = rec.modalities().into_iter().map(|m| modality_msg(m) as i32).collect();
            if stored != derived {
                return Err(format!("goal {} lists modalities {stored:?}, its kind implies {derived:?}", g.index));
            }
            Ok(rec)
        })
        .collect::<Result<Vec<_>, String>>()?;
    let trajectories = goals
        .trajectories
        .into_iter()
        .map(|t| {
            Ok(TrajectoryRecord {
                goal_index: t.goal_index,
                dt: t.dt,
                path_dt: t.path_dt,
                controls: unflatten::<2>(&t.controls, "controls")?,
                poses: unflatten::<3>(&t.poses, "poses")?,
                path_100hz: unflatten::<2>(&t.path_100hz, "path_100hz")?,
                cost: t.cost,
                reached: t.reached,
                collision_free: t.collision_free,
                min_clearance: t.min_clearance,
                final_dist: t.final_dist,
                closest_dist: t.closest_dist,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    if trajectories.len() != goal_records.len() {
        return Err(format!("{} goals but {} trajectories", goal_records.len(), trajectories.len()));
    }
    let dropped = goals
        .dropped
        .into_iter()
        .map(|d| {
            Ok(DroppedGoalRecord {
                label: d.label,
                bbox: bbox_rec(&d.r#box.ok_or("a dropped goal lacks its box")?),
                code: d.reason_code,
                message: d.message,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let rot = &l.rotation;
    Ok(FrameRecord {
        frame_id: info.frame_id,
        timestamp_ns: info.source_timestamp_ns,
        width: info.image_width,
        height: info.image_height,
        intrinsics: [k.fx, k.fy, k.cx, k.cy],
        rgb_jpeg: image.data.to_vec(),
        detections,
        plane: GroundPlane {
            normal: [p.normal_x, p.normal_y, p.normal_z],
            offset: p.offset,
            n_inliers: p.n_inliers as usize,
            inlier_ratio: p.inlier_ratio,
            rms_residual: p.rms_residual,
        },
        leveling: Leveling {
            rotation: [[rot[0], rot[1], rot[2]], [rot[3], rot[4], rot[5]], [rot[6], rot[7], rot[8]]],
            translation: [l.translation[0], l.translation[1], l.translation[2]],
            camera_height: l.camera_height,
            pitch: l.pitch,
            roll: l.roll,
        },
        n_valid: info.n_valid as usize,
        counts: CellCounts { free: c.free as usize, occupied: c.occupied as usize, unknown: c.unknown as usize },
        classes,
        esdf,
        goals: goal_records,
        trajectories,
        dropped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_of_identity_and_quarter_turn() {
        let q = quaternion(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!((q.w - 1.0).abs() < 1e-12 && q.x.abs() < 1e-12);
        // 90° about z: x → y.
        let q = quaternion(&[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q.z - h).abs() < 1e-12 && (q.w - h).abs() < 1e-12, "{q:?}");
        // The camera-to-robot rotation of a level camera (robot x = cam z, y = −cam x, z = −cam y).
        let m = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
        let q = quaternion(&m);
        let n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        assert!((n - 1.0).abs() < 1e-12);
        // Rotating the camera's z axis must give robot x.
        let (x, y, z, w) = (q.x, q.y, q.z, q.w);
        let r02 = 2.0 * (x * z + y * w);
        let r12 = 2.0 * (y * z - x * w);
        let r22 = 1.0 - 2.0 * (x * x + y * y);
        assert!((r02 - 1.0).abs() < 1e-12 && r12.abs() < 1e-12 && r22.abs() < 1e-12);
    }

    #[test]
    fn grids_transpose_and_back() {
        let spec = GridSpec { nx: 3, ny: 2, resolution: 0.5, origin_x: 1.0, origin_y: -0.5 };
        let g = Grid { spec, data: vec![0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0] };
        let fgg = foxglove_grid(1, &g, ESDF_FIELD, fg::packed_element_field::NumericType::Float32, |v, o| {
            o.extend_from_slice(&v.to_le_bytes())
        });
        // Foxglove row 0 (iy = 0) holds ix = 0, 1, 2: vega indices 0, 2, 4.
        let row0: Vec<f32> =
            fgg.data[..12].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert_eq!(row0, vec![0.0, 2.0, 4.0]);
        assert_eq!(fgg.column_count, 3);
        assert_eq!(fgg.row_stride, 12);
        let back =
            grid_back::<f32, 4>(&fgg, spec, ESDF_FIELD, fg::packed_element_field::NumericType::Float32, f32::from_le_bytes)
                .unwrap();
        assert_eq!(back, g);
        let wrong = GridSpec { nx: 2, ny: 3, ..spec };
        assert!(
            grid_back::<f32, 4>(&fgg, wrong, ESDF_FIELD, fg::packed_element_field::NumericType::Float32, f32::from_le_bytes)
                .is_err()
        );
    }
}

//! Levelling: the rigid transform from the camera frame to the robot frame implied by the floor plane.
//!
//! Robot z is the floor normal (toward the camera), robot x the optical axis projected onto the floor,
//! robot y = z × x (left), and the origin the camera's foot on the floor, so `t = (0, 0, h)`.
//! Pitch is the optical axis' angle below the horizon; roll is positive when the image's right edge is
//! lower than its left (the camera turned clockwise about its optical axis, seen from behind):
//! with `u` the floor normal in the camera frame, `pitch = atan2(−u_z, √(u_x² + u_y²))` and
//! `roll = atan2(−u_x, −u_y)`.

use crate::{GeometryReject, GroundPlane, LevelParams, Leveling};

/// The camera → robot transform of `plane`. Rejects a plane whose normal is within
/// `min_axis_to_normal_deg` of the optical axis (no heading) and a non-finite or degenerate plane.
pub fn level(plane: &GroundPlane, params: &LevelParams) -> Result<Leveling, GeometryReject> {
    let [ux, uy, uz] = plane.normal;
    let norm = (ux * ux + uy * uy + uz * uz).sqrt();
    if !(norm.is_finite() && norm > 1e-9 && plane.offset.is_finite()) {
        return Err(GeometryReject::InvalidParams {
            what: "plane normal must be finite and non-zero",
        });
    }
    let u = [ux / norm, uy / norm, uz / norm];
    // optical axis e_z minus its normal component
    let f = [-u[2] * u[0], -u[2] * u[1], 1.0 - u[2] * u[2]];
    let fnorm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    let axis_to_normal_deg = fnorm.clamp(0.0, 1.0).asin().to_degrees();
    if axis_to_normal_deg.is_nan()
        || axis_to_normal_deg < params.min_axis_to_normal_deg
        || fnorm < 1e-9
    {
        return Err(GeometryReject::LookingStraightDown {
            axis_to_normal_deg,
            min_deg: params.min_axis_to_normal_deg,
        });
    }
    let x = [f[0] / fnorm, f[1] / fnorm, f[2] / fnorm];
    let z = u;
    let y = [
        z[1] * x[2] - z[2] * x[1],
        z[2] * x[0] - z[0] * x[2],
        z[0] * x[1] - z[1] * x[0],
    ];
    let h = plane.offset / norm;
    Ok(Leveling {
        rotation: [x, y, z],
        translation: [0.0, 0.0, h],
        camera_height: h,
        pitch: (-u[2]).atan2((u[0] * u[0] + u[1] * u[1]).sqrt()),
        roll: (-u[0]).atan2(-u[1]),
    })
}

//! The `python:` source against the stand-in model `python/tests/adapters/synthetic_floor.py`.

use std::path::PathBuf;

use rayon::prelude::*;
use vega_perception::{Frame, FrameSource, ImageFrame, PerceptionError, SourceInfo, SyntheticParams, SyntheticSource};
use vega_pyhost::{PyHostError, PythonSource, PythonSpec};

fn adapters_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../python/tests/adapters"))
}

fn open(spec: &str) -> Result<PythonSource, PyHostError> {
    vega_pyhost::add_sys_path(&adapters_dir()).unwrap();
    PythonSource::open(spec)
}

const SYNTH: &str = "synthetic:3:64x48";

#[test]
fn specs_parse_and_bad_ones_say_why() {
    let s = PythonSpec::parse("python:vega_bench.adapters.moge:infer@video:clip@2.mp4@5").unwrap();
    assert_eq!(s.module, "vega_bench.adapters.moge");
    assert_eq!(s.function, "infer");
    assert_eq!(s.inner, "video:clip@2.mp4@5");
    assert_eq!(PythonSpec::parse("python:m:Cls.method@synthetic").unwrap().function, "Cls.method");
    for bad in ["python:m:f", "python:m@synthetic", "python:1m:f@synthetic", "python:m:f@", "python:m:f@python:a:b@synthetic", "video:x"] {
        assert!(matches!(PythonSpec::parse(bad), Err(PyHostError::BadSpec { .. })), "{bad}");
    }
}

#[test]
fn the_floor_model_gives_the_frame_its_points_intrinsics_and_box() {
    let src = open(&format!("python:synthetic_floor:floor@{SYNTH}")).unwrap();
    let info = src.describe();
    assert_eq!(info.kind, "python");
    assert_eq!(info.models[0], "synthetic floor (test stand-in)");
    assert_eq!(src.len(), None);
    let f = src.frame(2).unwrap();
    let synth = SyntheticSource::new(3, SyntheticParams { width: 64, height: 48, ..SyntheticParams::default() }).unwrap();
    let truth = synth.frame(2).unwrap();
    assert_eq!((f.id, f.width, f.height, f.timestamp_ns), (2, 64, 48, truth.timestamp_ns));
    assert_eq!(f.rgb, truth.rgb, "the RGB is the inner source's");
    assert_eq!((f.intrinsics.fx, f.intrinsics.cx), (0.8 * 64.0, 31.5));
    assert_eq!(f.detections.len(), 1);
    assert_eq!(f.detections[0].label, "box");
    // Python computes the box in float64; vega keeps float32.
    assert_eq!(f.detections[0].bbox, [0.4f64 * 64.0, 0.6 * 48.0, 0.6 * 64.0, 0.9 * 48.0].map(|x| x as f32));
    // The bottom row sees the floor, the top row the sky above the horizon (invalid, NaN).
    let (w, h) = (64usize, 48usize);
    assert_eq!(f.mask[(h - 1) * w + w / 2], 1);
    assert_eq!(f.mask[w / 2], 0);
    assert!(f.points[w / 2].iter().all(|c| c.is_nan()));
    let p = f.points[(h - 1) * w + w / 2];
    assert!(p[1] > 0.0 && p[2] > 0.0, "below and in front: {p:?}");
    assert!(f.try_point_map().is_ok());
}

#[test]
fn pixels_reach_python_and_numpy_boxes_and_fitted_intrinsics_work() {
    let synth = SyntheticSource::new(3, SyntheticParams { width: 64, height: 48, ..SyntheticParams::default() }).unwrap();
    let rgb = synth.frame(0).unwrap().rgb;
    let mean_red = rgb.iter().step_by(3).map(|&r| r as f64).sum::<f64>() / (64.0 * 48.0);
    let f = open(&format!("python:synthetic_floor:floor_mean_colour@{SYNTH}")).unwrap().frame(0).unwrap();
    assert_eq!(f.detections[0].label, format!("red{}", mean_red.floor() as u64));

    let f = open(&format!("python:synthetic_floor:floor_no_intrinsics@{SYNTH}")).unwrap().frame(0).unwrap();
    assert!((f.intrinsics.fx - 51.2).abs() < 1e-3 && (f.intrinsics.cy - 23.5).abs() < 1e-3, "{:?}", f.intrinsics);
}

#[test]
fn what_the_function_leaves_out_comes_from_the_inner_source() {
    let f = open(&format!("python:synthetic_floor:detections_only@{SYNTH}")).unwrap().frame(1).unwrap();
    let want = SyntheticSource::new(3, SyntheticParams { width: 64, height: 48, ..SyntheticParams::default() })
        .unwrap()
        .frame(1)
        .unwrap();
    assert_eq!(f.points.len(), want.points.len());
    assert_eq!(f.mask, want.mask);
    assert_eq!(f.intrinsics, want.intrinsics);
    assert!(f.truth.is_some());
    assert_eq!(f.detections.len(), 1);
    assert_eq!(f.detections[0].label, "thing");
}

/// An RGB-only source (what a video is) for the host.
struct Flat;

impl FrameSource for Flat {
    fn describe(&self) -> SourceInfo {
        SourceInfo { spec: "flat".into(), kind: "flat".into(), description: "grey".into(), models: vec![] }
    }
    fn len(&self) -> Option<u64> {
        Some(4)
    }
    fn has_geometry(&self) -> bool {
        false
    }
    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        Err(PerceptionError::NoGeometry { frame: id, spec: "flat".into() })
    }
    fn image(&self, id: u64) -> Result<ImageFrame, PerceptionError> {
        Ok(ImageFrame { id, timestamp_ns: id * 7, width: 40, height: 30, rgb: vec![100; 40 * 30 * 3], intrinsics: None })
    }
}

fn over_flat(function: &str) -> PythonSource {
    vega_pyhost::add_sys_path(&adapters_dir()).unwrap();
    let spec = PythonSpec::parse(&format!("python:synthetic_floor:{function}@flat")).unwrap();
    PythonSource::with_inner(spec, Box::new(Flat)).unwrap()
}

#[test]
fn rgb_only_sources_need_points_from_the_function() {
    let src = over_flat("floor");
    assert_eq!(src.len(), Some(4));
    let f = src.frame(3).unwrap();
    assert_eq!((f.width, f.height, f.timestamp_ns), (40, 30, 21));
    assert!(f.n_valid() > 100);
    let e = over_flat("detections_only").frame(0).unwrap_err();
    assert!(matches!(e, PerceptionError::Model { frame: 0, .. }), "{e}");
    assert!(e.to_string().contains("no \"points\""), "{e}");
}

#[test]
fn frames_requested_from_many_threads_are_the_sequential_frames() {
    let src = open(&format!("python:synthetic_floor:floor_mean_colour@{SYNTH}")).unwrap();
    // Points hold NaN (invalid pixels), so frames compare by their bits.
    let key = |f: Frame| {
        let bits: Vec<u32> = f.points.iter().flat_map(|p| p.map(f32::to_bits)).collect();
        (f.id, f.timestamp_ns, f.rgb, f.mask, bits, f.detections, format!("{:?}", f.intrinsics))
    };
    let seq: Vec<_> = (0..12).map(|k| key(src.frame(k).unwrap())).collect();
    let par: Vec<_> = (0..12u64).into_par_iter().map(|k| key(src.frame(k).unwrap())).collect();
    assert!(par == seq, "frames from rayon threads differ from the sequential ones");
}

fn frame_error(function: &str) -> String {
    let e = open(&format!("python:synthetic_floor:{function}@{SYNTH}")).unwrap().frame(5).unwrap_err();
    assert!(matches!(e, PerceptionError::Model { frame: 5, .. }), "{function}: {e}");
    e.to_string()
}

#[test]
fn bad_outputs_and_exceptions_are_errors_of_the_frame_naming_the_key() {
    let e = frame_error("raises");
    assert!(e.contains("Traceback") && e.contains("ValueError: model exploded on purpose") && e.contains("synthetic_floor.py"), "{e}");
    assert!(frame_error("not_a_dict").contains("returned a list"));
    let e = frame_error("wrong_shape");
    assert!(e.contains("\"points\"") && e.contains("[48, 64]") && e.contains("(H, W, 3)"), "{e}");
    let e = frame_error("wrong_dtype");
    assert!(e.contains("\"points\"") && e.contains("int32"), "{e}");
    assert!(frame_error("unknown_key").contains("unknown key \"point\""));
    let e = frame_error("bad_box");
    assert!(e.contains("\"detections\"") && e.contains("3 numbers"), "{e}");
    assert!(frame_error("normalised_intrinsics").contains("normalised"));
}

#[test]
fn missing_modules_and_functions_fail_at_open() {
    match open(&format!("python:no_such_module_here:f@{SYNTH}")) {
        Err(PyHostError::Import { module, reason }) => {
            assert_eq!(module, "no_such_module_here");
            assert!(reason.contains("ModuleNotFoundError"), "{reason}");
        }
        other => panic!("{:?}", other.err()),
    }
    assert!(matches!(open(&format!("python:synthetic_floor:nope@{SYNTH}")), Err(PyHostError::Function { .. })));
    assert!(matches!(open(&format!("python:synthetic_floor:NOT_CALLABLE@{SYNTH}")), Err(PyHostError::Function { .. })));
    assert!(matches!(open("python:synthetic_floor:floor@nonsense:1"), Err(PyHostError::Source(_))));
}

//! The geometry pipeline against the PyTorch reference
//! (`tools/reference/crops.py` -> `fixtures/crops/crops.safetensors`) on
//! real KITTI calibration files and frames from `../shared/data/kitti`:
//! projected 2D boxes, LiDAR to camera, point crops and bilinear image
//! crops (also from an image with padded rows). Fails when the data is
//! missing under CI=true, skips otherwise.

use std::path::Path;

use crate::common::{close, kitti_root, read_tensors};
use autoselect::kitti;
use autoselect::pipeline::crops;
use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::Image;

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (&a, &b)) in got.iter().zip(want).enumerate() {
        assert!(close(a, b), "{what}[{k}]: {a} vs reference {b}");
    }
}

#[test]
fn crops_match_the_pytorch_reference() {
    let Some(root) = kitti_root() else { return };
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/crops/crops.safetensors");
    let (t, meta) = read_tensors(&fixture);
    let (shape, raw) = &t["boxes"];
    let boxes: Vec<Box3d> = raw
        .chunks_exact(7)
        .map(|b| Box3d {
            x: b[0],
            y: b[1],
            z: b[2],
            l: b[3],
            w: b[4],
            h: b[5],
            ry: b[6],
        })
        .collect();
    assert_eq!(shape[0], boxes.len());
    let p: usize = meta["num_points"].parse().unwrap();
    let sizes: Vec<usize> = meta["sizes"]
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let images: Vec<&str> = meta["images"].split(',').collect();
    for (calib_name, image_name) in meta["calibs"].split(',').zip(images) {
        let calib = kitti::read_calib(&root.join(format!("calib/{calib_name}.txt"))).unwrap();
        let image = kitti::read_png(&root.join(format!("images/{image_name}"))).unwrap();
        let key = |k: &str| &t[&format!("{calib_name}.{k}")].1;

        let m = calib.velo_to_rect();
        assert_close("velo_to_rect", m.as_flattened(), key("velo_to_rect"));
        let xyxy: Vec<[f64; 4]> = boxes
            .iter()
            .map(|b| crops::projected_xyxy(b, &calib))
            .collect();
        assert_close("xyxy", xyxy.as_flattened(), key("xyxy"));
        let b2: Vec<[f64; 4]> = boxes.iter().map(|b| crops::box2d(b, &calib)).collect();
        assert_close("box2d", b2.as_flattened(), key("box2d"));

        let scan: Vec<[f32; 4]> = key("scan")
            .chunks_exact(4)
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32])
            .collect();
        let mut rect = Vec::new();
        crops::scan_to_rect(&scan, &m, &mut rect);
        let mut points = vec![0.0f32; boxes.len() * p * 4];
        let inside: Vec<f64> = boxes
            .iter()
            .zip(points.chunks_exact_mut(p * 4))
            .map(|(b, out)| crops::point_crop(&rect, b, out) as f64)
            .collect();
        assert_eq!(&inside, key("inside"), "{calib_name}: inside counts");
        let points: Vec<f64> = points.iter().map(|&v| f64::from(v)).collect();
        assert_close("points", &points, key("points"));

        // The same image with padded rows (stride > 3 width) crops the same.
        let stride = 3 * image.width + 5;
        let mut padded = vec![0xAB; stride * image.height];
        for (dst, src) in padded
            .chunks_exact_mut(stride)
            .zip(image.data.chunks_exact(image.stride))
        {
            dst[..src.len()].copy_from_slice(src);
        }
        let padded = Image::new(image.width, image.height, stride, &padded).unwrap();
        let view = Image::from_rgb(&image).unwrap();
        for &s in &sizes {
            let mut crop = vec![0.0f32; boxes.len() * 3 * s * s];
            let mut again = crop.clone();
            for ((x, out), out2) in xyxy
                .iter()
                .zip(crop.chunks_exact_mut(3 * s * s))
                .zip(again.chunks_exact_mut(3 * s * s))
            {
                crops::image_crop(&view, *x, out);
                crops::image_crop(&padded, *x, out2);
            }
            assert_eq!(crop, again, "{calib_name}: padded stride changes the crop");
            let crop: Vec<f64> = crop.iter().map(|&v| f64::from(v)).collect();
            assert_close(
                &format!("{calib_name}.crop{s}"),
                &crop,
                key(&format!("crop{s}")),
            );
        }
    }
}

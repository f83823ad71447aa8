//! Cost of one localization cycle (height correction, fusion over overlap zones, tracking,
//! link fixes), from the cameras' detections on: 5 markers under one camera, and 50 markers
//! under 4 overlapping cameras (issue 7: 30 Hz on one core needs < 33 ms).
use adis::server::marker_fixes;
use adis_common::rng::Rng;
use adis_localize::eval_tracking::DownCamera;
use adis_localize::fuse::{CameraView, Detection, FusionParams};
use adis_localize::pipeline::Pipeline;
use adis_localize::tracker::TrackerParams;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn cameras(n: usize) -> Vec<DownCamera> {
    // A row (n = 1) or a 2 x 2 grid with 0.6 m overlaps.
    (0..n)
        .map(|i| DownCamera {
            floor_point_m: [(i % 2) as f64 * 3.2, (i / 2) as f64 * 2.3],
            height_m: 3.0,
            yaw_rad: 0.0,
            focal_px: 500.0,
            size_px: [640, 480],
        })
        .collect()
}

struct Scene {
    cams: Vec<DownCamera>,
    pipeline: Pipeline,
    markers: usize,
    rng: Rng,
    t_us: u64,
}

impl Scene {
    fn new(n_cams: usize, markers: usize) -> Scene {
        let cams = cameras(n_cams);
        let views = cams
            .iter()
            .enumerate()
            .map(|(i, c)| CameraView {
                camera_id: i as u16 + 1,
                footprint: c.footprint(),
                height_m: c.height_m,
                floor_point_m: c.floor_point_m,
            })
            .collect();
        Scene {
            cams,
            pipeline: Pipeline::new(
                views,
                FusionParams::default(),
                TrackerParams::default(),
                vec![],
                vec![0.0],
            ),
            markers,
            rng: Rng::new(3),
            t_us: 0,
        }
    }

    /// Marker k on its own circle, 0.3 m/s.
    fn truth(&self, k: usize) -> [f64; 3] {
        let span = if self.cams.len() > 1 {
            [3.2, 2.3]
        } else {
            [1.0, 0.8]
        };
        let (cx, cy) = (
            (k % 10) as f64 / 10.0 * span[0],
            (k / 10) as f64 / 5.0 * span[1],
        );
        let a = self.t_us as f64 * 1e-6 * 0.3 / 0.1 + k as f64;
        [cx + 0.1 * a.cos(), cy + 0.1 * a.sin(), 0.0]
    }

    fn cycle(&mut self) -> usize {
        self.t_us += 33_333;
        let mut dets = Vec::with_capacity(self.markers * 2);
        for k in 0..self.markers {
            let p = self.truth(k);
            for (ci, c) in self.cams.iter().enumerate() {
                if let Some(px) = c.project(p) {
                    if px[0] > 2.0 && px[1] > 2.0 && px[0] < 638.0 && px[1] < 478.0 {
                        let px = [
                            px[0] + 0.3 * self.rng.normal(),
                            px[1] + 0.3 * self.rng.normal(),
                        ];
                        dets.push(Detection {
                            camera: ci,
                            position_m: c.to_floor(px),
                            colour: 0,
                        });
                    }
                }
            }
        }
        let fixes = self.pipeline.step(self.t_us, &dets);
        marker_fixes(&fixes).len()
    }
}

fn bench(c: &mut Criterion) {
    for (name, cams, markers) in [
        ("5 markers, 1 camera", 1, 5),
        ("50 markers, 4 cameras", 4, 50),
    ] {
        let mut s = Scene::new(cams, markers);
        for _ in 0..30 {
            s.cycle();
        }
        assert_eq!(s.cycle(), markers, "{name}: every marker tracked");
        c.bench_function(&format!("localize cycle: {name}"), |b| {
            b.iter(|| black_box(s.cycle()))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);

use pp_sim::cameras::CameraRig;
use pp_sim::scene::SceneSpec;
use pp_sim::tasks::Task;
use pp_sim::world::World;

fn main() {
    let t = std::env::args().nth(1).unwrap_or("close_drawer".into());
    let mut spec = SceneSpec::new(Task::from_name(&t).unwrap());
    spec.markers = true;
    spec.distractors = true;
    let mut w = World::new(spec, CameraRig::stereo()).unwrap();
    let mut buf = vec![0u8; 640 * 480 * 3];
    for v in 0..2 {
        let t0 = std::time::Instant::now();
        w.render(v, &mut buf).unwrap();
        eprintln!("render {v}: {:?}", t0.elapsed());
        let t0 = std::time::Instant::now();
        w.render(v, &mut buf).unwrap();
        eprintln!("render {v}: {:?}", t0.elapsed());
        let f = std::fs::File::create(format!("/tmp/view{v}.ppm")).unwrap();
        use std::io::Write;
        let mut f = std::io::BufWriter::new(f);
        write!(f, "P6\n640 480\n255\n").unwrap();
        f.write_all(&buf).unwrap();
    }
    let t0 = std::time::Instant::now();
    w.step(1000);
    eprintln!("1000 steps: {:?} {:?}", t0.elapsed(), w.episode());
}

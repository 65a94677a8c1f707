fn main() {
    let mut big = 0;
    let mut n = 0;
    for i in 0..300 {
        let w = eomap_tools::data::sim::simulate_scene(3, i);
        for p in w.drivable.iter().chain(&w.crosswalks) {
            n += 1;
            if p.len() > 16 {
                big += 1;
            }
        }
    }
    println!("{big} of {n} polygons have more than 16 vertices");
}

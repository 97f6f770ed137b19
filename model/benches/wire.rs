//! Encoding and decoding the bulk messages (issue 20): one 320 x 240 depth image (what the
//! camera sends), the same frame as a depth cloud, and one 160 x 160 elevation map, each as
//! protobuf (the wire) and as the JSON view (the wire before), beside the floor measured in the
//! same run: a copy of the same data bytes (`memcpy`).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use hexapod_model::messages::{
    decode, decode_json, encode, encode_json, pack_f32, DepthImage, ElevationMap, Grid, Header,
    Message, PackedElementField, PointCloud, Pose, Time, BODY_FRAME, GROUND_FRAME,
};

fn depth_image() -> DepthImage {
    let (width, height) = (320u32, 240u32);
    // Depths of ground seen from above at a slant, 1 to 2.2 m, with a pixel in 100 missing.
    let depths_mm = (0..width * height).map(|i| match i % 100 {
        0 => 0,
        _ => 1000 + (i / width) as u16 * 5 + (i % 7) as u16,
    });
    let header = Header::new(Time::from_nanos(1_234_567_890), 9, "depth_camera");
    DepthImage::from_depths_mm(header, width, height, depths_mm)
}

fn cloud() -> PointCloud {
    let (width, height) = (320u32, 240u32);
    let values = (0..width * height).flat_map(|i| {
        let f = i as f32;
        [
            1.0 + f * 1e-5,
            (f * 0.37).sin(),
            -0.5 + (f * 0.11).cos() * 0.1,
        ]
    });
    PointCloud {
        header: Header::new(Time::from_nanos(1_234_567_890), 9, BODY_FRAME),
        pose: Pose::identity(),
        width,
        height,
        point_stride: 12,
        fields: PackedElementField::float32_fields(&["x", "y", "z"]),
        data: pack_f32(values),
    }
}

fn map() -> ElevationMap {
    let cells = (0..160 * 160).map(|i| [(i as f32 * 0.013).sin() * 0.1, 1e-4]);
    let header = Header::new(Time::from_nanos(1_234_567_890), 9, GROUND_FRAME);
    ElevationMap(Grid::pack(
        header,
        (-2.0, -2.0),
        0.025,
        160,
        ["height", "variance"],
        cells,
    ))
}

/// One message's group: the floor, then protobuf and JSON each way.
fn bench_message<T: Message>(c: &mut Criterion, name: &str, message: &T, data: &[u8]) {
    let protobuf = encode(message);
    let json = encode_json(message);
    let mut g = c.benchmark_group(name);
    g.throughput(Throughput::Bytes(data.len() as u64));
    // The floor: the data bytes copied into a buffer already there (an allocation per copy
    // measured the allocator's page faults instead: 75 us for the map's 205 kB).
    let mut copy = vec![0u8; data.len()];
    g.bench_function("baseline_memcpy_of_the_data", |b| {
        b.iter(|| copy.copy_from_slice(black_box(data)))
    });
    g.bench_function("encode_protobuf", |b| b.iter(|| encode(black_box(message))));
    g.bench_function("decode_protobuf", |b| {
        b.iter(|| decode::<T>(black_box(&protobuf), None).unwrap())
    });
    g.bench_function("encode_json", |b| {
        b.iter(|| encode_json(black_box(message)))
    });
    g.bench_function("decode_json", |b| {
        b.iter(|| decode_json::<T>(black_box(&json)).unwrap())
    });
    println!(
        "{name}: {} data bytes, {} protobuf, {} JSON",
        data.len(),
        protobuf.len(),
        json.len()
    );
    g.finish();
}

fn wire(c: &mut Criterion) {
    let image = depth_image();
    bench_message(c, "depth_image_320x240", &image, &image.data.0);
    let cloud = cloud();
    bench_message(c, "cloud_320x240", &cloud, &cloud.data.0);
    let map = map();
    bench_message(c, "map_160x160", &map, &map.0.data.0);
}

criterion_group!(benches, wire);
criterion_main!(benches);

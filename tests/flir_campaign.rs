//! A campaign whose TIR images are FLIR radiometric JPEGs (`tir.jpg`): raw counts come from the
//! FFF block; with `embedded_constants = true` the camera's own Planck constants apply.
mod common;
use arrow_array::cast::AsArray;
use arrow_array::types::Float32Type;
use common::*;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

#[test]
fn radiometric_jpeg_as_tir_image() {
    let Some(flir) = shared("reference/flir_thermimage/IR_2412.jpg") else { return };
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    // The FLIR SC660 image is 640×480: give the rig's TIR camera that size.
    let cal = std::fs::read_to_string(c.join("calibration.toml")).unwrap();
    let tir_at = cal.find("[cameras.tir]").unwrap();
    let (head, tail) = cal.split_at(tir_at);
    let tail = tail.replacen("width = 232", "width = 640", 1).replacen("height = 174", "height = 480", 1);
    std::fs::write(c.join("calibration.toml"), format!("{head}{tail}")).unwrap();
    let thermal = "[thermal]\nemissivity = 0.95\nreflected_temp_c = 20.0\natmosphere_temp_c = 20.0\nrelative_humidity = 0.5\ndistance = 1.0\nembedded_constants = true\n";
    std::fs::write(c.join("campaign.toml"), format!("name = \"flir\"\nformat_version = 1\n{thermal}")).unwrap();
    for room in ["room00", "room01"] {
        std::fs::write(c.join(format!("rooms/{room}/room.toml")), "").unwrap();
        for scan in ["s000", "s001", "s002"] {
            let d = c.join(format!("rooms/{room}/scans/{scan}"));
            std::fs::remove_file(d.join("tir.png")).unwrap();
            std::fs::copy(&flir, d.join("tir.jpg")).unwrap();
        }
    }
    let out = t.path().join("out");
    let o = run(&c, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = std::fs::File::open(out.join("points/room=room00/scan=s000/part-0.parquet")).unwrap();
    let mut n = 0;
    for b in ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap() {
        let b = b.unwrap();
        for t in b.column_by_name("temperature_c").unwrap().as_primitive::<Float32Type>().iter().flatten() {
            // Thermimage's range for this image with its embedded settings: 22.7359 … 35.2504 °C.
            assert!((22.73..=35.26).contains(&t), "{t}");
            n += 1;
        }
    }
    assert!(n > 100, "{n}");
}

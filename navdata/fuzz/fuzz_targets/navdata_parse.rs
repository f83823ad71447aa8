//! No input panics the navdata view, the typed parser, the SI conversion or the capture reader.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(view) = navdata::NavdataView::new_checked(data) {
        for o in view.options() {
            let _ = navdata::NavOption::decode(o.tag, o.data);
        }
    }
    if let Ok(nav) = navdata::Navdata::parse(data) {
        for o in nav.options() {
            let _ = o;
        }
        if let Some(d) = nav.demo() {
            let _ = navdata::si::demo(&d);
        }
    }
    if let Ok(recs) = navdata::capture::records(data) {
        for r in recs.flatten() {
            let _ = navdata::Navdata::parse(r.packet);
        }
    }
});

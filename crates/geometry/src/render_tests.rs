//! Tests of `render`, beside it.

use super::*;

/// An axis-aligned closed box; each side's two triangles go to groups `g0` and `g1`.
fn boxed(mesh: &mut TriMesh, lo: Vec3, hi: Vec3, g0: u32, g1: u32) {
    let base = mesh.positions.len() as u32;
    for k in 0..8 {
        let pick = |bit: usize, axis: usize| if k >> bit & 1 == 1 { hi[axis] } else { lo[axis] };
        mesh.positions.push([pick(0, 0), pick(1, 1), pick(2, 2)]);
    }
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    for q in quads {
        mesh.triangles.push([base + q[0], base + q[1], base + q[2]]);
        mesh.triangles.push([base + q[0], base + q[2], base + q[3]]);
        mesh.face_group.extend([g0, g1]);
    }
}

fn two_group_box() -> TriMesh {
    let mut m = TriMesh { groups: vec!["Fuselage".into(), "wing_left".into()], ..Default::default() };
    boxed(&mut m, [0.0, -1.0, -0.5], [4.0, 1.0, 0.5], 0, 1);
    m
}

/// The palette index a pixel is a shade of, if any.
fn classify(p: [u8; 3]) -> Option<usize> {
    let p = p.map(|v| v as f32);
    PALETTE.iter().position(|c| {
        let c = c.map(|v| v as f32);
        let s = (p[0] * c[0] + p[1] * c[1] + p[2] * c[2]) / (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        (AMBIENT - 0.02..=1.02).contains(&s) && (0..3).all(|k| (p[k] - s * c[k]).abs() <= 3.0)
    })
}

/// Per palette index: (pixel count, mean x, mean y) inside panel `k`.
fn census(img: &Image, k: usize, title: bool) -> Vec<(usize, f64, f64)> {
    let r = layout(img.width, img.height, title).panels[k];
    let mut out = vec![(0usize, 0.0, 0.0); PALETTE.len()];
    for y in r.y..r.y + r.h {
        for x in r.x..r.x + r.w {
            if let Some(i) = classify(img.pixel(x, y)) {
                out[i].0 += 1;
                out[i].1 += x as f64;
                out[i].2 += y as f64;
            }
        }
    }
    for o in &mut out {
        if o.0 > 0 {
            o.1 /= o.0 as f64;
            o.2 /= o.0 as f64;
        }
    }
    out
}

#[test]
fn box_of_two_groups_shows_both_colours_in_every_view() {
    let m = two_group_box();
    let opts = RenderOptions { width: 640, height: 480, title: Some("Test box".into()) };
    let img = render_views(&m, &Colouring::by_group(&m), &opts);
    assert_eq!((img.width, img.height, img.rgb.len()), (640, 480, 640 * 480 * 3));
    for k in 0..4 {
        let c = census(&img, k, true);
        assert!(c[0].0 > 200 && c[1].0 > 200, "panel {k}: {:?}", &c[..2]);
    }
    let far = img.rgb.chunks(3).filter(|p| p.iter().zip(BACKGROUND).any(|(a, b)| a.abs_diff(b) > 30)).count();
    assert!(far > 10_000, "{far} non-background pixels");
}

#[test]
fn views_are_oriented_like_openvsp() {
    // Nose box at small x, tail box at large x, a wing box out on +y (right).
    let mut m = TriMesh { groups: vec!["nose".into(), "tail".into(), "right".into()], ..Default::default() };
    boxed(&mut m, [0.0, -0.5, -0.5], [1.0, 0.5, 0.5], 0, 0);
    boxed(&mut m, [3.0, -0.5, -0.5], [4.0, 0.5, 2.0], 1, 1);
    boxed(&mut m, [1.5, 2.0, -0.1], [2.5, 3.0, 0.1], 2, 2);
    let img = render_views(&m, &Colouring::by_group(&m), &RenderOptions { width: 800, height: 600, title: None });
    let (top, side, front) = (census(&img, 0, false), census(&img, 1, false), census(&img, 2, false));
    assert!(top[0].2 < top[1].2, "top view: nose above tail");
    assert!(top[2].1 > top[0].1, "top view: right wing on the right");
    assert!(side[0].1 < side[1].1, "side view: nose on the left");
    assert!(side[1].2 < side[0].2, "side view: tall tail reaches higher");
    assert!(front[2].1 < front[0].1, "front view: right wing on the viewer's left");
    assert!(front[0].0 > 0 && front[2].0 > 0);
}

#[test]
fn empty_mesh_renders_background_and_text_only() {
    let m = TriMesh::default();
    let opts = RenderOptions { title: Some("empty".into()), ..Default::default() };
    let img = render_views(&m, &Colouring::by_group(&m), &opts);
    assert_eq!((img.width, img.height), (1600, 1200));
    assert!(img.rgb.chunks(3).all(|p| p == BACKGROUND || p == TEXT || p == DIVIDER));
    assert!(img.rgb.chunks(3).any(|p| p == TEXT));
}

#[test]
fn bad_input_and_tiny_images_do_not_panic() {
    let mut m = two_group_box();
    let n = m.positions.len() as u32;
    m.positions.push([f64::NAN, 0.0, 0.0]);
    m.positions.push([1.0, 1.0, 1.0]);
    m.triangles.extend([[n, 0, 1], [n + 1, n + 1, 0], [0, 1, 999], [0, 0, 0]]);
    m.face_group.extend([0, 1]); // shorter than triangles on purpose
    let mut c = Colouring::by_group(&m);
    c.face_colour.truncate(3);
    c.labels.push("a very long label that will never fit in the legend box at all".into());
    for (w, h) in [(1, 1), (0, 0), (2, 1), (7, 300), (300, 7), (64, 48)] {
        let img = render_views(&m, &c, &RenderOptions { width: w, height: h, title: Some("t".into()) });
        assert_eq!(img.rgb.len(), img.width as usize * img.height as usize * 3);
        assert_eq!((img.width, img.height), (w.max(1), h.max(1)));
    }
    // Everything far outside the panels (a huge but finite coordinate) is clipped away.
    let mut far = two_group_box();
    far.positions[0] = [1e30, -1e30, 1e30];
    let img = render_views(&far, &Colouring::by_group(&far), &RenderOptions::default());
    assert_eq!(img.rgb.len(), 1600 * 1200 * 3);
}

#[test]
fn legend_truncates_and_summarises() {
    assert_eq!(truncate("abcdef", 4), "ab..");
    assert_eq!(truncate("abc", 4), "abc");
    let mut m = two_group_box();
    m.groups = (0..200).map(|i| format!("group_{i}")).collect();
    let img = render_views(&m, &Colouring::by_group(&m), &RenderOptions { width: 400, height: 300, title: None });
    assert_eq!(img.rgb.len(), 400 * 300 * 3);
}

#[test]
fn write_png_writes_a_png() {
    let m = two_group_box();
    let img = render_views(&m, &Colouring::by_group(&m), &RenderOptions { width: 120, height: 90, title: None });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("views.png");
    write_png(&img, &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(&[0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n']));
}

use super::*;

#[test]
fn scopes_share_variables_and_round_trip() {
    let store = ParamStore::new(1);
    let conv = store
        .scope("encoder")
        .pp(1)
        .conv2d(2, 3, 3, 1, true)
        .unwrap();
    let _bn = store.scope("encoder").pp(3).batch_norm(3).unwrap();
    let names = store.names().unwrap();
    assert!(names.contains(&"encoder.1.weight".to_string()));
    assert!(names.contains(&"encoder.3.running_var".to_string()));
    assert_eq!(store.trainable().unwrap().len(), 4);
    let dir = std::env::temp_dir().join(format!("xpoint-params-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("p.safetensors");
    store.save(&path).unwrap();
    let other = ParamStore::new(2);
    let conv2 = other
        .scope("encoder")
        .pp(1)
        .conv2d(2, 3, 3, 1, true)
        .unwrap();
    other.scope("encoder").pp(3).batch_norm(3).unwrap();
    other.load(&path).unwrap();
    let d = (conv.weight() - conv2.weight())
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap();
    assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
    let shapes = store.shapes().unwrap();
    assert_eq!(shapes[0], ("encoder.1.bias".to_string(), vec![3]));
    let ones = Tensor::ones(3, DType::F32, &Device::Cpu).unwrap();
    store.set("encoder.1.bias", &ones).unwrap();
    let b = store.tensor("encoder.1.bias").unwrap().unwrap();
    assert_eq!(b.to_vec1::<f32>().unwrap(), [1.0; 3]);
    assert!(store.set("encoder.1.weight", &ones).is_err());
    assert!(store.set("nope", &ones).is_err());
    let missing = ParamStore::new(0);
    missing.scope("x").conv2d(1, 1, 1, 0, false).unwrap();
    assert!(missing.load(&dir.join("nope.safetensors")).is_err());
}

/// The calls a small layer makes: weight, bias and a norm, in that order.
fn make_layer(s: &Scope) -> Vec<Tensor> {
    vec![
        s.get("fc.weight", &[3, 2], ParamInit::Uniform(-1.0, 1.0))
            .unwrap(),
        s.get("fc.bias", &[3], ParamInit::Uniform(-1.0, 1.0))
            .unwrap(),
        s.get("norm.weight", &[2], ParamInit::Const(1.0)).unwrap(),
    ]
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// The pack of [`packed_layer`]: bias and norm first, a gap of 2, then the weight.
const LAYOUT: [PackPart<'static>; 4] = [
    PackPart::Param("fc.bias", &[3]),
    PackPart::Param("norm.weight", &[2]),
    PackPart::Zeros(2),
    PackPart::Param("fc.weight", &[3, 2]),
];

/// A packed layer ([`LAYOUT`]).
fn packed_layer(seed: u64) -> (ParamStore, Tensor, Vec<Tensor>) {
    let store = ParamStore::new(seed);
    let s = store.scope("m");
    let pack = s.pack("packed", &LAYOUT).unwrap();
    let views = make_layer(&s);
    (store, pack, views)
}

#[test]
fn packed_parts_initialise_and_train_as_variables_of_their_own() {
    let plain = ParamStore::new(7);
    let own = make_layer(&plain.scope("m"));
    let (store, pack, views) = packed_layer(7);
    // The same draws, in the order of the calls, whatever the packing order.
    for (a, b) in own.iter().zip(&views) {
        assert_eq!(values(a), values(b));
        assert_eq!(a.dims(), b.dims());
    }
    let p = values(&pack);
    assert_eq!(p.len(), 3 + 2 + 2 + 6);
    assert_eq!(&p[..3], values(&views[1]).as_slice());
    assert_eq!(&p[5..7], &[0.0, 0.0]);
    // State-dict entries are the parts; the trainable variable is the pack.
    assert_eq!(store.names().unwrap(), plain.names().unwrap());
    assert_eq!(store.shapes().unwrap(), plain.shapes().unwrap());
    let trainable = store.trainable().unwrap();
    assert_eq!(trainable.len(), 1);
    assert_eq!(trainable[0].0, "m.packed");
    // Gradients through the views reach the pack and split back by name.
    let x = Tensor::new(&[[0.5f32, -2.0]], &Device::Cpu).unwrap();
    let loss = |v: &[Tensor]| {
        let y = x
            .matmul(&v[0].t().unwrap())
            .unwrap()
            .broadcast_add(&v[1])
            .unwrap();
        (y.sqr().unwrap().sum_all().unwrap() + v[2].sum_all().unwrap()).unwrap()
    };
    let (g_own, g_packed) = (
        loss(&own).backward().unwrap(),
        loss(&views).backward().unwrap(),
    );
    let want = plain.named_grads(&g_own).unwrap();
    let got = store.named_grads(&g_packed).unwrap();
    assert_eq!(want.len(), 3);
    for ((n1, a), (n2, b)) in want.iter().zip(&got) {
        assert_eq!(n1, n2);
        assert_eq!(values(a), values(b), "{n1}");
    }
    // An update of the pack shows through the views taken before it.
    let ones = Tensor::ones(13, DType::F32, &Device::Cpu).unwrap();
    store.set("m.packed", &ones).unwrap();
    assert_eq!(values(&views[0]), vec![1.0; 6]);
}

#[test]
fn packed_parts_load_save_and_set_by_name() {
    let (store, pack, views) = packed_layer(1);
    let w = Tensor::new(&[[1f32, 2.], [3., 4.], [5., 6.]], &Device::Cpu).unwrap();
    store.set("m.fc.weight", &w).unwrap();
    assert_eq!(values(&views[0]), [1., 2., 3., 4., 5., 6.]);
    assert_eq!(values(&pack)[7..], [1., 2., 3., 4., 5., 6.]);
    // From a view of the pack itself.
    let doubled = (store.tensor("m.fc.bias").unwrap().unwrap() * 2.0).unwrap();
    store.set("m.fc.bias", &doubled).unwrap();
    assert!(store.set("m.fc.weight", &doubled).is_err());
    // A checkpoint of a packed store loads into a plain one and back.
    let dir = std::env::temp_dir().join(format!("xpoint-pack-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("p.safetensors");
    store.save(&path).unwrap();
    let plain = ParamStore::new(9);
    let own = make_layer(&plain.scope("m"));
    plain.load(&path).unwrap();
    for (a, b) in own.iter().zip(&views) {
        assert_eq!(values(a), values(b));
    }
    let (other, _, views2) = packed_layer(5);
    other.load(&path).unwrap();
    for (a, b) in views2.iter().zip(&views) {
        assert_eq!(values(a), values(b));
    }
    std::fs::remove_dir_all(&dir).unwrap();
    // Names that exist cannot be packed again; shapes must agree.
    let s = store.scope("m");
    assert!(s
        .pack("other", &[PackPart::Param("fc.bias", &[3])])
        .is_err());
    assert!(s.pack("packed", &[]).is_err());
    // The same layout again (a layer built twice on one scope) is the same pack.
    let again = s.pack("packed", &LAYOUT).unwrap();
    assert_eq!(again.id(), pack.id());
    assert!(s.get("fc.bias", &[4], ParamInit::Const(0.0)).is_err());
    assert!(s.get("packed", &[13], ParamInit::Const(0.0)).is_err());
}

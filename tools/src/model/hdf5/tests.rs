//! Files written by h5py 3.16 (HDF5 1.14), zlib-compressed and hex-encoded below. Made with:
//!
//! ```python
//! a = (np.arange(6, dtype="<f4").reshape(2, 3) - 2.5) * 0.5
//! with h5py.File("latest.h5", "w", libver="latest") as f:  # superblock v3, OHDR v2
//!     g = f.create_group("g1/sub"); g.create_dataset("w", data=a)
//!     f.attrs["s"] = "héllo"; f.attrs["fixed"] = np.array([b"ab", b"cde"])
//!     g.attrs["n"] = np.array(["x", "yz", ""], dtype=h5py.string_dtype())
//!     f.create_dataset("be", data=a.astype(">f4"))
//!     f.create_dataset("single", data=a, chunks=(2, 3))  # single-chunk index
//!     f.create_dataset("farray", data=a, chunks=(1, 3))  # fixed-array index
//!     d = f.create_group("dense")  # dense links and attributes (fractal heaps)
//!     for i in range(9): d.create_group(f"m{i}"); d.attrs[f"a{i}"] = i
//! with h5py.File("earliest.h5", "w") as f:  # superblock v0, symbol tables
//!     f.create_dataset("data", data=a)
//!     m = f.create_group("many")  # a two-level group B-tree
//!     for i in range(200): m[f"l{i:03}"] = f["data"]
//!     f.create_dataset("chunks", data=np.arange(150, dtype="<f4").reshape(30, 5) - 75,
//!                      chunks=(1, 2))  # a two-level chunk B-tree, partial edge chunks
//!     f.create_dataset("v", data=np.arange(7, dtype="<f4"), chunks=(3,))
//!     f.create_dataset("z", data=a, chunks=(1, 3), compression="gzip")
//!     f.create_dataset("i", data=np.arange(3, dtype="<i4"))
//!     f.create_dataset("d", data=np.arange(3, dtype="<f8"))
//!     f.create_dataset("e", data=np.zeros((0,), dtype="<f4"))
//!     f.create_dataset("sc", data=np.float32(1.5))
//!     # + "compact": [[1, 2], [3, 4]] f32 with H5D_COMPACT layout (low-level API)
//!     f.attrs["s"] = b"fixed bytes"; f.attrs["v"] = "vlen"; f.attrs["list"] = [b"a", b"bb"]
//!     f.attrs["vlist"] = np.array(["p", "qq"], dtype=h5py.string_dtype())
//!     f.attrs["empty"] = np.array([]); f.attrs["num"] = 3.0
//!     # + many.attrs["sp"] = b"pad  " as a 5-byte H5T_STR_SPACEPAD string (low-level API)
//! # userblock.h5: a 512-byte user block (superblock v2 at 512), dataset "w" = a
//! ```

use std::io::Read;

use super::*;

const LATEST: &str = "\
    78daed5a6f6c9345187fee7dfb8fae836e16d78dfd29dba28b7c58bb3f058cb2514a2d38ddc236824609dddae192b122\
    b3b333122631338360304c91047573648862fca0d3912898e022e18333c1e042624c14a231468c7e11f7a1dedd7bd7f7\
    6ddf0d1632b48bf76b2ef73ccf3d77f7dcf3dc3d97dcdbc1a03f906d2db0ca160b70241806ee53783793178d3f56d918\
    f46f91206eb7037c6e54c4d5acd92a0102306503aea49d9e0f9978792e18d43139c8009392a2f10cd3645ddb22efc84c\
    b214d230f4d60b7dcc0429576b2b073362291949ee89b57911eb19800542f9f525f1f998602326a067cfa05bb9612d5b\
    6d94cf507c2b13da3e88c7a8097802540e204908315f02775d3a2f3b00e5b84a8811182ec8b340de3e4c19b1b5b2d582\
    572223607bc0c9271a868cc7a3dede438d1b820fdbaac95a25709015f6403e42807d4b8b12010b7589892c8f2d93c86d\
    1ed2cd845b1d001d9df14818ee428ad7b053935ee575a80ddac3916b6b4b4374ce763e27eedc3dfb9c7810392d144863\
    83810dce79aec379daf6c9be276f2bdc2b6f1e6ea773f1857bd3d787b62de8d6cfb2e4e02848d81d926c406eee8b91cc\
    77055c1a8c17936d387b1a22a925615234ab7897f7fe5ef5d502bb2f97b90fc906d9ea312f9ead746cfcc7ef88fb88a3\
    76b0b87bf85594438ea9a923b4674fa8ef4f76d141d60fa33381f5413f3ed856eea547d88a274a365e09acf7fbf0184c\
    126463b6b03a7af2b05bb938f62b57847225bcbd5269bea790b99f46f34091c215f2cba06161177fe5e8cb4fb3489d03\
    a8c7a5ff2c2eeb305d8765750f6d686ca039ccaee62c60f993e0a9f3a7babaa2ea6681393651df736a9ed38e134febf7\
    fa32101010101010101010101010101010f897716e18977a80b3fd00eb70a9c374ddf0dcef0573c9c9030b7b4ce9e9ec\
    ded915f988bd0498ec44680c47ba7b2251f66232653bd63a8fa775d876e7d63d79e6c2696182304198a035c1d712f42b\
    1f50f0518670c540a9d2b604ff1494ddf8e572b24b06581c686ede083ef6788a7a111c2084b93e1a9eb54b2658bc25d8\
    0424114afccd556b4b2f7b38e54b82f42f53c023323f18343d95a15db81ea8e0b27bbb4e7e4ca36e247a5934ea43c5e9\
    51df919876049ac98338b70f416aadced704713c076f9966afdd05905a7ff1bcb9d2d7d2100063196c9660391665837c\
    62aa1836513238fdc79bd04ec99f43bf8f4025257b075f7d17765372fb41eb2528a564e5f9addfc00394dc3dd1f113ec\
    a5e4cc131d33b09592efc7462e8bab3ee340cf6e0d4b31684c82c7e99e3972b5c9f97ff406c90b96b9f2c2183bc5dc5d\
    c90f2d86dbce0b86d4bc5041f2423997855efa36a69c783ef3cd4f7c45b265c8a5c857406a8d263d25f4c45b20976896\
    93c5015ccf6b2a83eda00a8e6f4ed4c27e8de07467ec41b85f2378ad64a8152e6a04d72efeb517eed608463febff14bc\
    9a59260e4e5d80318dc697f9ab7e85df3482f1c3a71237b2c3ade258dec93d1ef4fb921f42295e2cfd7e5206196c643b\
    86dc60b700fb774a7dca95a7ea78743a48a753a5d391743ad53a1d59a753a3d331e8746a753a469d8e57a763d2e9acd6\
    e998753a6b743a16b1a90416d7f9e77f79a0b85a7b0281b4cbfd8a93df2ed22e8f235f65aa8e6a98ea820295a97943c3\
    d4ba56a88c7754c3ac6e2d549935e6221185ff0eff0041f32d25\
";

const EARLIEST: &str = "\
    78daed5d416c63d515fddf4e82990cc5c30c8c8119705baaba2aad7c1327f9ae28313043dd96824b91ea05a50e33a141\
    cc4c8d268c4c85848b103208210b51ea56aaeaa55575e165165531acdc9da56eb2f432cb2caa2a8b4af43aff7c8fff4d\
    5e72199532f9bc1b5dddbce79373f3aedff9ffbd6f7ffbede2b9c76f3b76cf316764898433e5249d49fb1456fb6bb81d\
    3c5e4174111b889d58d07febee6329f427c19fc885fffe99a7cf9f779cd8985fe6c94ef9b18076b9e5c78c63edcb60c5\
    f38f9446b11b3cff88bd137e3c8179d59e1e4fb45d3b8e19e23a7127c13f57ab7eff499e9fd313f3b6ba72319dde27af\
    cba87f4c4c7037e08bf91d98e6cceeecdb8ef3cc1f214fa4ef77fc299c764e279cd3afe3f169fe9f468fc7623e61024a\
    89bbfcebaea5c47f54fb429f879f3df9d4b9514d82ff6af39707e34b88ed3f1c8cf31033bf3b1887a238e9f8c1b8e038\
    e17d7873cee7d17cdcefb8d8c7042a4e1e175df371b1fc981feba887f708c63f638f19d634d6fe88670b7bfdefec0ff3\
    efcbdcc7fee1278ef301fbfbec4df6f73ef1f1ef727c87bdc1fe16fb9be87f83639dfd35f61afb3afaab1c2fb1afb15f\
    64afa0ff598e65f667d84bec4fa0bfc8f11c7b81fd21760ffd398e59f607d933ec0fa03fcdf10c7b8afd147b12fdc739\
    26d8a7466df69d8ffdfe6d8e5bec43f64df601fafb1c7bec1bec5df60efadb1c5bec4df6067b1dfd558e15f6127b813d\
    8bfe34c7e4e8f7518e1e73f6c0c3b1ce5e18b547bf7f74fd39a82ffb87ac027b1d87ae36c71efb70d4665527a1ec34c7\
    2c7b81bdc45e417f95639dbdc1de646fa1bfcdb1c3de65df60efa1bfcf71c0bec93e64df42ff36c79dd1ef8f72edd813\
    8fa29e1c93eca7d853ec67d09fe6f8007b86fd41f62cfa731c3df687d80bece7d05fe4f8047b89fd19f632fa9fe55861\
    bfc8bec67e09fd558eebec35f6d7d8ebe87f83e39bec6fb137d8df41ffbb1cdf636fb2bfcffec1a3e63a0735c699f5b9\
    0b9572f7cfbffdd86ddcfb6fd739f99ff89f465d6bdd0b956af7579572e57667763d7636580dc4f648697bf9fad9a7b7\
    6c0f2dd6ac593b12fb2a67166dac1b8b4fff3ff61153eaf57c52894b29716925eea8d8c595f59551bcbc72e5d551bcb0\
    f6ca9597ae3ace353cfe1bc417033ce22ae2d50b7ebcf0ebcbd5950bebe37d71f9737ade33cafa679538ef33ee0b8ffa\
    f31ed4b1a81c4f49892b2b719588d5714d399eaa125753e2ea519b8fae723e2a716525aee246a38e87d5b7a19c2f4d25\
    aea5c4b523364f3bcaf17495b80d25ae17b13af695e31928719b4adc306275dc528e675b89dbd1d6c78d561d13caf124\
    95b89412978e581d33caf16495384f892b44ac8ec1ebe0879e6794b80d25ae178b561dfbcaf10c94b84d256e18913ade\
    f0be48a9c7aa125753e2ea113b0e3494e3692a712d25ae1db5e3a9723c5d256e4389eb45ac8e7de578064adca612378c\
    581db794e3d956e276b4f589d8f93da11c4f52894b2971e988d531a31c4f5689f394b842c4ea58548ea7a4c49595b84a\
    c4eab8a61c4f5589ab2971f588d5b1a11c4f53896b2971eda8cdc769e57c54e26a4a5c7d3a62f351399ea612d752e2da\
    11ab6347399eae12b7a1c4f52256c7be723c03256e53891b46a48ec1fbcf7b7f09ef8b8fe31d132e6f384e8dee9f00fe\
    6ed77f4f4ed2095e424800e7dbe8ed44bd3f3ae3bef17e49793ed956e276b4e7a778c4f64bcaf12495b89412978e581d\
    33caf16495384f892b44ac8e45e5784a4a5c5989ab44ac8e6bcaf15495b89a12578f581d1bcaf13495b89612d78e581d\
    3bcaf17495b80d25ae17b13af695e31928719b4adc306275dc528e675b89dbd1d6672a62eb47e578924a5c4a894b47a4\
    8efee715dc39beff36b82f37388f0ebe173e1fa41e0a1fd72adf0febb3f370789e05b79205f5aa9dc7ba11eddee3e041\
    3b813782d7d12efd10f9d16efd087f87f6f0c78868677e82fcd8cf569f447eb4379e42fee0fefa9f223fda5bdf457eb4\
    b3d9f0f59a1a85af3bf4e6c2fbe7e22fc08bfb4f9acf21dfcc519e1f67c6f322b82f7bbc2ec30d2de9603d7707c61b9c\
    274fa2bec11fdc89faa2d9398dfa06c73bdcf8d20bf621f7a0bec1faee5ec799dca0f7cf203fdac9fb901fede25dc88f\
    76ea6be041bbf275e447bbf300f2a3bdfd0de447dbfb26f263bf5ec70d20c1eb6ffd6f213fdac96f230fdae507f17768\
    b7bf83183c7e3ff2078fa3b0c1fb77d672e1eb00dd85f071686731bc2f2b78e1fd45231f5e27ffcff69fcae3615689f3\
    94b842c4ce6745e5784a4a5c5989ab44ac8e6bcaf15495b89a12578f581d1bcaf13495b89612d78e581d3bcaf17495b8\
    0d25ae17b13af695e31928719b4adc306275dc528e675b89dbd1d62762afd72594e3492a7129252e1db13a6694e3c92a\
    719e125788581d8bcaf19494b8b2125789481d03bb94f577fe1c09710e711e3187b880b888b884e821e6fd48e023f011\
    f8087c043e021f818fc047e023f0cd816f0e7c73e09b03df1cf8e6c03707be39f0cd816f0e7cf3e09b07df3cf8e6c137\
    0fbe79f0cd836f1e7cf3e09b075f0e7c39f0e5c097035f0e7c39f0e5c097035f0e7c39f02d806f017c0be05b00df02f8\
    16c0b700be05f02d806f017c8be05b04df22f816c1b708be45f02d826f117c8be05b04df12f896c0b704be25f02d816f\
    097c4be05b02df12f896c0e781cf039f073e0f7c1ef83cf079e0f3c0e781cf035f1e7c79f0e5c197075f1e7c79f0e5c1\
    97075f1e7c799f8fa00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e\
    08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20\
    e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a0\
    0f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e\
    08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa20e883a00f823e08fa205f1faed8a759b366cd\
    da91b93ea05ccf6f2b713bdafdc14c94f6630927a11c4f52894b297169252ea3c46595384f892b2871a3cfe876274ea8\
    f273cbef0b5f56dad3567f6e795c7c6e792cbe550952faaff605af607fa1f36af47aacbbcfe768270ef9bbf22b7e0c70\
    274df3e6a570fb6c58968e5dce58b366cd9a356bd6ac1d0ddb5d373a5f1daf03e5bad1b41e1cdebaffba517e69c09601\
    27d78bdb0277cab45f34e0f67c59c1b1fd71326f42e0ee34edc30c38993765c0c9bc6981bbcbb40f33e064deac0127f3\
    7a0277dab40f33e064dea20127f396042e65da8f1870326fc5809379d704ee6e43deaa0127f3d60c3899b72e70f718f2\
    360c3899b769c0c9bc2d81bbd790b76dc0c9bc1d034ee6ed0adc1943de0d034ee6ed1970326f5fe0ce1af20e0c389977\
    d380937987c7ec7ed89a356b5fe675637ebc5e0cae0f1e76bd3195d81f278fc369034e1e573302e71af2660d3899d733\
    e064de82c0c50c798b069cc4970c3899b72c70a6cbe415034ee65d33e064deaac099ce6f35034ee6ad1b7092b72170d3\
    86bc4d034ee66d1970326f5be04cb769750c3899b76bc0c9bc1b02778b216fcf809379fb069ccc3b1038938e370d3899\
    7768c0c9bc5b0277ab21efb60127f3ee18707be6abd8471e33e44d1870326fd28093795302376bc89b36e064de8c0127\
    f36605eeb821af67c0c9bc05034ee62d0adc6d86bc25034ee62d1b70326f45e0be62c8bb66c0c9bc55034ee6ad09dced\
    86bc75034ee66d1870326f53e09286bc2d034ee66d1b70326f47e04e18f2760d389977c38093797b027787216fdf8093\
    7907069cccbb69b89e654d677b5fb7f7afdcb8ae1b3a3fdd325e8fdce8ebf4b176fdfa9266e2696cdc84ebe8f89ed7ed\
    4dc7e7ad63e1e3ad5cfffd4b3cbe67dd32bbef69d05eafb066cd9a356bd66eeaf5d3cc81ef7b8c19aef7c46f703d35cb\
    8fbbbbebb320dfe871d7b9b8fac2a595f5d5f1ba61e2fd91c3b7af5f3a9b587b953ec7f5d3def73d1eb62e3f8e75d029\
    e7fa3fbb9fdd3f2beb7ff075326bd6ac59b366cd9a356b37eb3afae0eb90f13debe6e42e349970c6ebe6d07a3926ae3f\
    baf35839ca2b79cd88d423d8472ce35a78c1c9cd3ab94fe3ce217559465de43b001b47aa1ed2d4fbaa3df508762cce11\
    ab4742ec876e74fc3f9fdd7f27d5baa98f1ffe7d9cd30e3e06d6497d70303e78fd2cf83ea5a06ec1e7c706007cccad53\
    fcfdc17ce9e068f2fac1387c0ca933683837e971c7bf9e913ce47a8629aae79d2be6dd6ec1ebcbbb072ea7c05e2f8cfa\
    ef9898d77ffbe7d997bee8fb3a7ff0d8534fb813f363f2fb6746f6c28bb5d58be9e75f5d5fbd1aaa4ba0a66b9756afec\
    773de8f9e7c3b88077655cb730fee597fd3823f055f1ff966fb76b0b6bd6ac59b366cd9a356bd6ac59b366edb3da096c\
    fc83cb371d6cc8e5f7d65ec3e377bbee81df5b3bdaef07df5b1bdbe5a9e0f169e64939975ebcbaeef318beffd6ddffba\
    8c3bc13b85fea01d0fe599d9cd730d898cffaf22cf8cc8331daa8b9f67f57275fd55c77c9dda743df7b8e381676ab7be\
    575eb9ec3f1f269ed05f270aff0571c8a68f\
";

const USERBLOCK: &str = "\
    78da636018052319747ab8b8f172497131717030303041c4fe43810417846f00552b1e3dbbdcdfc325884961cf65d96c\
    645cc12484ac1106b89818181918d87818801463f961989d1ed4737edcfecb8bc14e025ac0a802f401132323d4170ccc\
    501a9dcf2cc2c028a820cfc002e6293088733088d70359ac40d7327371007dc2ccc8c001512b01b368c1e08f4a3fb3b2\
    ded1043d0a46c1281805a38048b0603f0383031037ec03623b20db1e28660f00fedf34af\
";

fn unhex(s: &str) -> Vec<u8> {
    let z: Vec<u8> = (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect();
    let mut out = Vec::new();
    flate2::read::ZlibDecoder::new(&z[..])
        .read_to_end(&mut out)
        .unwrap();
    out
}

const A: [f32; 6] = [-1.25, -0.75, -0.25, 0.25, 0.75, 1.25];

fn err<T>(r: Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn latest_format() {
    let bytes = unhex(LATEST);
    let f = File::parse(&bytes).unwrap();
    let root = f.root().unwrap();
    assert!(root.is_group());
    assert_eq!(
        root.members().unwrap(),
        ["be", "dense", "farray", "g1", "single"]
    );
    assert_eq!(root.attr_string("s").unwrap().unwrap(), "héllo");
    assert_eq!(root.attr_strings("fixed").unwrap().unwrap(), ["ab", "cde"]);
    assert_eq!(root.attr_strings("nope").unwrap(), None);
    let sub = f.open("/g1/sub").unwrap();
    assert_eq!(sub.path(), "/g1/sub");
    assert_eq!(sub.attr_strings("n").unwrap().unwrap(), ["x", "yz", ""]);
    for path in ["g1/sub/w", "be", "single"] {
        let (shape, v) = f.open(path).unwrap().read_f32().unwrap();
        assert_eq!((shape, v), (vec![2, 3], A.to_vec()), "{path}");
    }
    assert!(!f.open("be").unwrap().is_group());
    assert!(err(f.open("farray").unwrap().read_f32()).contains("chunk index type 3"));
    let dense = f.open("dense").unwrap();
    assert!(err(dense.members()).contains("dense link storage"));
    assert!(err(dense.attr_string("a0")).contains("dense attribute storage"));
    assert!(err(f.open("g1/nope")).contains("`/g1/nope` not found"));
}

#[test]
fn earliest_format() {
    let bytes = unhex(EARLIEST);
    let f = File::parse(&bytes).unwrap();
    let root = f.root().unwrap();
    let many = f.open("many").unwrap();
    let names = many.members().unwrap();
    assert_eq!(names.len(), 200);
    assert_eq!(names[137], "l137");
    assert_eq!(f.open("many/l137").unwrap().read_f32().unwrap().1, A);
    assert_eq!(many.attr_string("sp").unwrap().unwrap(), "pad");
    let (shape, v) = f.open("chunks").unwrap().read_f32().unwrap();
    assert_eq!(shape, [30, 5]);
    assert_eq!(v, (0..150).map(|i| i as f32 - 75.0).collect::<Vec<_>>());
    let (shape, v) = f.open("v").unwrap().read_f32().unwrap();
    assert_eq!((shape, v), (vec![7], (0..7).map(|i| i as f32).collect()));
    let read = |p: &str| f.open(p).unwrap().read_f32();
    assert_eq!(read("e").unwrap(), (vec![0], vec![]));
    assert_eq!(read("sc").unwrap(), (vec![], vec![1.5]));
    assert_eq!(
        read("compact").unwrap(),
        (vec![2, 2], vec![1.0, 2.0, 3.0, 4.0])
    );
    assert!(err(read("z")).contains("filtered"));
    assert!(err(read("i")).contains("not IEEE f32"));
    assert!(err(read("d")).contains("not IEEE f32"));
    assert!(err(root.read_f32()).contains("not a dataset"));
    assert_eq!(root.attr_string("s").unwrap().unwrap(), "fixed bytes");
    assert_eq!(root.attr_string("v").unwrap().unwrap(), "vlen");
    assert_eq!(root.attr_strings("list").unwrap().unwrap(), ["a", "bb"]);
    assert_eq!(root.attr_strings("vlist").unwrap().unwrap(), ["p", "qq"]);
    assert_eq!(
        root.attr_strings("empty").unwrap().unwrap(),
        Vec::<String>::new()
    );
    assert!(err(root.attr_strings("num")).contains("not a string"));
    assert!(err(root.attr_string("list")).contains("2 strings"));
}

#[test]
fn user_block() {
    let bytes = unhex(USERBLOCK);
    let f = File::parse(&bytes).unwrap();
    assert_eq!(f.open("w").unwrap().read_f32().unwrap().1, A);
    let cut = File::parse(&bytes[..600]).and_then(|f| f.open("w").map(|_| ()));
    let e = err(cut);
    assert!(e.contains("bad object header"), "{e}");
}

/// Reads everything reachable; errors are fine, panics are not.
fn walk(o: &Object<'_, '_>, depth: usize) {
    for a in [
        "s", "fixed", "n", "v", "list", "vlist", "empty", "num", "sp", "a0",
    ] {
        let _ = o.attr_strings(a);
    }
    let _ = o.read_f32();
    if depth < 4 {
        for m in o.members().unwrap_or_default().iter().take(8) {
            if let Ok(Some(c)) = o.child(m) {
                walk(&c, depth + 1);
            }
        }
    }
}

#[test]
fn garbled_files_are_errors_not_panics() {
    let mut seed = 0x1234_5678_9abc_def1u64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for vector in [LATEST, EARLIEST, USERBLOCK] {
        let good = unhex(vector);
        for round in 0..600 {
            let mut b = good.clone();
            if round % 5 == 0 {
                b.truncate(next() as usize % b.len());
            } else {
                for _ in 0..1 + next() % 3 {
                    let at = next() as usize % b.len();
                    b[at] = if round % 2 == 0 { next() as u8 } else { 0xff };
                }
            }
            if let Ok(f) = File::parse(&b)
                && let Ok(root) = f.root()
            {
                walk(&root, 0);
            }
        }
    }
    for junk in [
        &b""[..],
        SIGNATURE,
        b"\x89HDF\r\n\x1a\n\x00",
        b"\x89HDF\r\n\x1a\n\x02\x08\x08",
    ] {
        assert!(
            File::parse(junk)
                .and_then(|f| f.root().map(|_| ()))
                .is_err()
        );
    }
}

use trajguide_tools::chart::{Chart, Series, line_chart, stack};

fn main() {
    let train: Vec<(f32, f32)> = (0..60)
        .map(|e| (e as f32, 2.0 * (-(e as f32) / 9.0).exp() + 0.004))
        .collect();
    let mut val: Vec<(f32, f32)> = (0..60)
        .map(|e| {
            (
                e as f32,
                2.3 * (-(e as f32) / 11.0).exp() + 0.02 + 0.01 * (e as f32).sin(),
            )
        })
        .collect();
    val[30].1 = f32::NAN;
    let series = [
        Series {
            label: "train",
            colour: [31, 119, 180],
            points: &train,
        },
        Series {
            label: "validation",
            colour: [255, 127, 14],
            points: &val,
        },
    ];
    let loss = line_chart(
        &Chart {
            title: "Training loss",
            x_label: "epoch",
            y_label: "MSE",
            series: &series,
            log_y: true,
        },
        640,
        320,
    );
    let truth: Vec<(f32, f32)> = (0..200)
        .map(|i| (i as f32 * 0.05, 0.6 * (i as f32 * 0.07).sin()))
        .collect();
    let pred: Vec<(f32, f32)> = truth
        .iter()
        .map(|&(t, y)| (t, y + 0.05 * (t * 7.0).cos()))
        .collect();
    let series = [
        Series {
            label: "target",
            colour: [90, 90, 90],
            points: &truth,
        },
        Series {
            label: "predicted",
            colour: [214, 39, 40],
            points: &pred,
        },
    ];
    let angle = line_chart(
        &Chart {
            title: "Steering angle",
            x_label: "time (s)",
            y_label: "angle (rad)",
            series: &series,
            log_y: false,
        },
        640,
        320,
    );
    let counts = [(0.0, 1200.0), (1.0, 2500.0), (2.0, 1800.0), (3.0, 3100.0)];
    let series = [Series {
        label: "",
        colour: [44, 160, 44],
        points: &counts,
    }];
    let small = line_chart(
        &Chart {
            title: "Frames per run",
            x_label: "run",
            y_label: "frames",
            series: &series,
            log_y: false,
        },
        360,
        220,
    );
    stack(&[loss, angle, small])
        .save("/tmp/chart_sample.png")
        .unwrap();
}

//! The shipped robot model and its standstill, for the unit tests.

use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::{RobotModel, Screws};

/// The model of the shipped `config/robot.toml`.
pub(crate) fn model() -> RobotModel {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot.toml");
    let config: RobotConfig = load_file(&path).expect("shipped robot.toml");
    RobotModel::from_config(&config).expect("the shipped model")
}

/// Every leg at the RCMKM standstill.
pub(crate) fn standstill(model: &RobotModel) -> Screws {
    [model
        .screws_from_leg(&model.rcmkm_leg_m)
        .expect("the standstill"); 6]
}

//! `fa-ddqn info`: what this build links and which accelerators it sees.

use anyhow::Result;

/// Prints versions, libtorch capabilities and devices, and runs one tensor operation to show
/// that libtorch loads.
pub fn run() -> Result<()> {
    println!("fa-ddqn {}", env!("CARGO_PKG_VERSION"));
    println!(
        "libtorch (build)  {}",
        option_env!("FA_DDQN_LIBTORCH").unwrap_or("found by torch-sys")
    );
    let probe = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]).sum(tch::Kind::Float);
    println!(
        "libtorch check    sum([1, 2, 3]) = {}",
        probe.double_value(&[])
    );
    println!("cpu threads       {}", tch::get_num_threads());
    println!(
        "openmp / mkl      {} / {}",
        tch::utils::has_openmp(),
        tch::utils::has_mkl()
    );
    let cuda = tch::Cuda::is_available();
    println!("cuda available    {cuda}");
    if cuda {
        println!("cuda devices      {}", tch::Cuda::device_count());
        println!("cudnn available   {}", tch::Cuda::cudnn_is_available());
    }
    Ok(())
}

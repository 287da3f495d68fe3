//! Without ONNX Runtime the error says how to install it (its own process: the environment
//! is process-wide).

#[test]
fn missing_onnx_runtime_says_how_to_install_it() {
    // SAFETY: this test binary runs this one test, before anything reads the environment.
    unsafe { std::env::set_var("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so") };
    let err = cyclesafe::onnx::environment().unwrap_err().to_string();
    assert!(err.contains("scripts/setup.sh") && err.contains("ORT_DYLIB_PATH"), "{err}");
    assert!(err.contains("/nonexistent/libonnxruntime.so"), "{err}");
    // Said once, and the same the next time.
    assert_eq!(err.matches("is not installed").count(), 1, "{err}");
    assert_eq!(cyclesafe::onnx::environment().unwrap_err().to_string(), err);
}

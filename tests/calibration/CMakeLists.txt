handrig_add_test(test_calibration
  SOURCES test_rig.cc test_formats.cc test_detect.cc test_cli.cc test_real_photos.cc
  DEPS handrig_calibration handrig_synth)

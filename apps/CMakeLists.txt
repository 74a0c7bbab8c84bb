# One three-line main per executable; each calls the library's RunX(argc, argv).
# An executable is built once its source and its module exist.
function(handrig_app_if exe lib)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${exe}.cc AND TARGET ${lib})
    handrig_add_app(${exe} ${lib})
    add_dependencies(handrig_apps ${exe})
  endif()
endfunction()

handrig_app_if(handrig-catalog handrig_core)
handrig_app_if(handrig-synth handrig_synth)
handrig_app_if(handrig-record handrig_capture)
handrig_app_if(handrig-calibrate handrig_calibration)
handrig_app_if(handrig-import handrig_triangulation)
handrig_app_if(handrig-triangulate handrig_triangulation)
handrig_app_if(handrig-fit handrig_fitting)
handrig_app_if(handrig-annotate handrig_annotator)
handrig_app_if(handrig-generate handrig_generation)

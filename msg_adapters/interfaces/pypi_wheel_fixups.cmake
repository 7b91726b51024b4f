# Included by the interface packages next to this file, after their find_package() calls.
#
# The ROS 2 wheels on PyPI export the include paths of the machine that built them
# (/opt/python/cp3XX-cp3XX/...) in the INTERFACE_INCLUDE_DIRECTORIES of their
# *__rosidl_generator_py targets; CMake refuses imported targets naming missing
# paths. Drop exactly those missing build-machine paths from the imported targets of
# the calling directory (our own build only: no installed file is modified). The
# generators find this machine's Python and NumPy headers themselves. On a regular
# ROS 2 install nothing matches and this is a no-op.

get_property(_e2d_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_e2d_target IN LISTS _e2d_imported_targets)
  get_target_property(_e2d_dirs ${_e2d_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _e2d_dirs)
    continue()
  endif()
  set(_e2d_kept "")
  foreach(_e2d_dir IN LISTS _e2d_dirs)
    if(_e2d_dir MATCHES "^/opt/python/" AND NOT EXISTS "${_e2d_dir}")
      message(STATUS "${PROJECT_NAME}: dropping missing wheel build path ${_e2d_dir} from ${_e2d_target}")
    else()
      list(APPEND _e2d_kept "${_e2d_dir}")
    endif()
  endforeach()
  set_target_properties(${_e2d_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_e2d_kept}")
endforeach()

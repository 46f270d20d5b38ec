# Repair Python/NumPy include directories recorded in imported targets.
#
# The ROS 2 Jazzy wheels on PyPI (ros-jazzy-*) ship CMake export files that
# were generated on the wheel build machine, so targets such as
# std_msgs::std_msgs__rosidl_generator_py carry
#   INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;
#                                  /opt/python/.../numpy/_core/include"
# CMake's generate step then fails with "Imported target ... includes
# non-existent path".
#
# minebl_fix_imported_python_includes() walks the IMPORTED_TARGETS of the
# current directory and, ONLY for entries of INTERFACE_INCLUDE_DIRECTORIES
# that do not exist on this machine, substitutes the include directories of
# the running interpreter (Python headers, or NumPy's headers for entries that
# name numpy).  Existing paths and generator expressions are left untouched,
# and when nothing is broken the function does nothing at all (it does not
# even call find_package), so an apt-installed ROS 2 Jazzy builds exactly as
# it would without this module.
#
# Call it after rosidl_generate_interfaces(), once every dependency has been
# found.  Needs CMake >= 3.21 (IMPORTED_TARGETS directory property).

function(minebl_fix_imported_python_includes)
  if(CMAKE_VERSION VERSION_LESS 3.21)
    message(STATUS "minebl_fix_imported_python_includes: CMake < 3.21, skipped")
    return()
  endif()

  get_directory_property(_targets IMPORTED_TARGETS)

  # Pass 1: collect the targets that record a non-existent include directory.
  set(_broken_targets "")
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs "${_target}" INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "\\$<" OR NOT IS_ABSOLUTE "${_dir}")
        continue()
      endif()
      if(NOT EXISTS "${_dir}")
        list(APPEND _broken_targets "${_target}")
        break()
      endif()
    endforeach()
  endforeach()

  if(NOT _broken_targets)
    return()
  endif()

  # Same components rosidl_generator_py asks for (Development.Module rather
  # than Development: the embedding library is not needed for an extension
  # module and is absent from some interpreters, e.g. static pyenv builds).
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

  set(_fixed 0)
  foreach(_target IN LISTS _broken_targets)
    get_target_property(_dirs "${_target}" INTERFACE_INCLUDE_DIRECTORIES)
    set(_new_dirs "")
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "\\$<" OR NOT IS_ABSOLUTE "${_dir}" OR EXISTS "${_dir}")
        list(APPEND _new_dirs "${_dir}")
      elseif(_dir MATCHES "numpy")
        list(APPEND _new_dirs ${Python3_NumPy_INCLUDE_DIRS})
      elseif(_dir MATCHES "/include/python[0-9]")
        list(APPEND _new_dirs ${Python3_INCLUDE_DIRS})
      else()
        # Not a Python path: leave it so CMake reports it as it normally would.
        message(WARNING
          "${_target} records non-existent include directory '${_dir}' "
          "that is not a Python/NumPy include directory; left unchanged")
        list(APPEND _new_dirs "${_dir}")
      endif()
    endforeach()
    list(REMOVE_DUPLICATES _new_dirs)
    set_target_properties("${_target}" PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new_dirs}")
    math(EXPR _fixed "${_fixed} + 1")
  endforeach()

  message(STATUS
    "minebl_fix_imported_python_includes: rewrote missing include dirs of ${_fixed} imported "
    "target(s) to ${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
endfunction()

//! The scenes shipped in `scenes/`, built into the binary (by `build.rs`), so
//! `drape run drum` and `drape serve` work from any folder and on a machine
//! without the source tree; and the catalogue the CLI and the server load
//! scenes by name from: the built-in ones plus, optionally, a folder of scene
//! files that overrides them name by name (`--scenes DIR`, for development).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::{Scene, SceneError, parse_str};

mod files {
    include!(concat!(env!("OUT_DIR"), "/builtin_scenes.rs"));
}

/// One built-in scene.
#[derive(Debug, Clone)]
pub struct Builtin {
    /// Its name: the stem of its file in `scenes/` (`drum` for `drum.json`).
    pub name: &'static str,
    /// The scene file's `description` (its first line; empty when it has none).
    pub description: String,
    /// The scene file, as shipped.
    pub text: &'static str,
}

impl Builtin {
    /// Parses and validates the scene. A built-in scene's mesh paths (an
    /// `obj` mesh) resolve against the working directory: it has no folder.
    pub fn load(&self) -> Result<Scene, SceneError> {
        parse_str(self.text, &format!("{} (built-in)", self.name), Path::new(""))
    }
}

/// Every built-in scene, sorted by name.
pub fn list() -> &'static [Builtin] {
    static LIST: OnceLock<Vec<Builtin>> = OnceLock::new();
    LIST.get_or_init(|| {
        files::SCENE_FILES
            .iter()
            .map(|&(name, text)| Builtin {
                name,
                description: description_of(text),
                text,
            })
            .collect()
    })
}

/// The built-in scene of that name.
pub fn get(name: &str) -> Option<&'static Builtin> {
    list().iter().find(|b| b.name == name)
}

/// The first line of a scene file's `description` (empty when the file has
/// none or is not JSON: that shows up as an error when the scene loads).
fn description_of(text: &str) -> String {
    let value: serde_json::Value = serde_json::from_str(text).unwrap_or_default();
    let desc = value
        .get("description")
        .and_then(|d| d.as_str())
        .unwrap_or_default();
    desc.lines().next().unwrap_or_default().to_string()
}

/// Whether `name` can be a scene name: 1 to 64 ASCII letters, digits, `_`
/// or `-`. Anything else (a `/`, `..`, a dot) is refused before any file
/// system access, so a name never reaches outside the scenes folder.
pub fn is_valid_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Why a scene could not be found or loaded by name.
#[derive(Debug, thiserror::Error)]
pub enum LookupError {
    /// Not a scene name (see [`is_valid_name`]).
    #[error("'{0}' is not a scene name (letters, digits, '_' and '-' only)")]
    BadName(String),
    /// No built-in scene and no file in the scenes folder of that name.
    #[error("no scene named '{name}' (known: {})", known.join(", "))]
    Unknown { name: String, known: Vec<String> },
    /// The scene exists but does not parse or validate.
    #[error(transparent)]
    Invalid(#[from] SceneError),
}

/// A scene as the command line names it: a file, or a name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SceneRef {
    /// A scene file (JSON); its OBJ paths resolve relative to it.
    File(PathBuf),
    /// A scene by name: a file of the `--scenes` folder, else a built-in scene.
    Name(String),
}

impl SceneRef {
    /// An argument that contains a `/` (or `\\`) or ends in `.json` is a
    /// path; anything else is a name (`drum`).
    pub fn parse(arg: &str) -> Self {
        if arg.contains('/') || arg.contains('\\') || arg.ends_with(".json") {
            SceneRef::File(PathBuf::from(arg))
        } else {
            SceneRef::Name(arg.to_string())
        }
    }
}

/// Scenes by name: the built-in ones, overridden and extended by the
/// `*.json` files of an optional folder.
#[derive(Debug, Clone, Default)]
pub struct Catalog {
    dir: Option<PathBuf>,
}

impl Catalog {
    /// The built-in scenes, and those of `dir` when given (a file there wins
    /// over a built-in scene of the same name).
    pub fn new(dir: Option<PathBuf>) -> Self {
        Self { dir }
    }

    /// The folder that overrides the built-in scenes, if any.
    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    /// Every scene name, sorted, each once.
    pub fn names(&self) -> Vec<String> {
        let mut names: Vec<String> = list().iter().map(|b| b.name.to_string()).collect();
        names.extend(self.dir_names());
        names.sort();
        names.dedup();
        names
    }

    /// The file a name maps to in the folder, when the folder has one.
    pub fn file(&self, name: &str) -> Option<PathBuf> {
        let dir = self.dir.as_ref()?;
        let path = dir.join(format!("{name}.json"));
        (is_valid_name(name) && path.is_file()).then_some(path)
    }

    /// Loads the scene of that name: the folder's file if it has one (its
    /// OBJ paths resolve relative to it), else the built-in scene.
    pub fn load(&self, name: &str) -> Result<Scene, LookupError> {
        if !is_valid_name(name) {
            return Err(LookupError::BadName(name.to_string()));
        }
        if let Some(path) = self.file(name) {
            return Ok(super::load(&path)?);
        }
        match get(name) {
            Some(b) => Ok(b.load()?),
            None => Err(LookupError::Unknown {
                name: name.to_string(),
                known: self.names(),
            }),
        }
    }

    /// Loads a scene the command line named (see [`SceneRef::parse`]). A
    /// missing file whose stem is a scene name says how to ask for that.
    pub fn load_ref(&self, r: &SceneRef) -> Result<Scene, LookupError> {
        match r {
            SceneRef::Name(name) => self.load(name),
            SceneRef::File(path) if path.is_file() => Ok(super::load(path)?),
            SceneRef::File(path) => {
                let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
                let hint = if self.names().iter().any(|n| n == stem) {
                    format!(" (the scene '{stem}' loads by its name: give `{stem}`)")
                } else {
                    String::new()
                };
                Err(LookupError::Invalid(SceneError {
                    file: path.display().to_string(),
                    field: "(file)".into(),
                    reason: format!("no such scene file{hint}"),
                }))
            }
        }
    }

    fn dir_names(&self) -> Vec<String> {
        let Some(dir) = &self.dir else {
            return Vec::new();
        };
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Vec::new();
        };
        entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "json") && p.is_file())
            .filter_map(|p| p.file_stem().and_then(|s| s.to_str()).map(str::to_string))
            .filter(|n| is_valid_name(n))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_scene_is_built_in_and_validates() {
        let shipped = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "json")
            })
            .count();
        assert_eq!(list().len(), shipped);
        for b in list() {
            let scene = b.load().unwrap_or_else(|e| panic!("{}: {e}", b.name));
            assert_eq!(scene.name, b.name, "a scene's name is its file stem");
            assert!(!b.description.is_empty(), "{}: no description", b.name);
            assert!(!b.description.contains('\n'));
        }
        assert!(get("drum").is_some());
        assert!(get("no_such_scene").is_none());
    }

    #[test]
    fn names_that_could_leave_the_folder_are_refused() {
        for bad in ["", "../drum", "a/b", "drum.json", ".", "x y", &"a".repeat(65)] {
            assert!(!is_valid_name(bad), "{bad:?}");
            let e = Catalog::default().load(bad).unwrap_err();
            assert!(matches!(e, LookupError::BadName(_)), "{bad:?}: {e}");
        }
        assert!(is_valid_name("drum_m2-5"));
    }

    #[test]
    fn an_argument_with_a_slash_or_json_suffix_is_a_path() {
        assert_eq!(SceneRef::parse("drum"), SceneRef::Name("drum".into()));
        assert_eq!(SceneRef::parse("drum.json"), SceneRef::File("drum.json".into()));
        assert_eq!(
            SceneRef::parse("scenes/drum"),
            SceneRef::File("scenes/drum".into())
        );
        let missing = SceneRef::parse("nowhere/drum.json");
        let e = Catalog::default().load_ref(&missing).unwrap_err().to_string();
        assert!(
            e.contains("nowhere/drum.json") && e.contains("no such scene file") && e.contains("`drum`"),
            "{e}"
        );
        assert_eq!(
            Catalog::default()
                .load_ref(&SceneRef::parse("drum"))
                .unwrap()
                .name,
            "drum"
        );
    }

    #[test]
    fn a_folder_overrides_and_extends_the_built_in_scenes() {
        let dir = std::env::temp_dir().join(format!("drape-builtin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut drum: serde_json::Value = serde_json::from_str(get("drum").unwrap().text).unwrap();
        drum["duration"] = serde_json::json!(1.25);
        std::fs::write(dir.join("drum.json"), drum.to_string()).unwrap();
        drum["name"] = serde_json::json!("mine");
        std::fs::write(dir.join("mine.json"), drum.to_string()).unwrap();
        std::fs::write(dir.join("notes.txt"), "not a scene").unwrap();
        let cat = Catalog::new(Some(dir.clone()));
        let names = cat.names();
        assert!(names.contains(&"mine".to_string()) && names.contains(&"tablecloth".to_string()));
        assert_eq!(names.iter().filter(|n| *n == "drum").count(), 1);
        assert_eq!(cat.load("drum").unwrap().duration, 1.25);
        assert_eq!(cat.load("mine").unwrap().name, "mine");
        assert_ne!(Catalog::default().load("drum").unwrap().duration, 1.25);
        match cat.load("nope") {
            Err(LookupError::Unknown { known, .. }) => assert!(known.contains(&"mine".to_string())),
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
